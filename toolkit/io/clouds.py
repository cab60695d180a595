"""Point-cloud files: PCD, PLY, LAS/LAZ, E57, XYZ/TXT/CSV text and Parquet.

`read_cloud(path)` returns a `Cloud` (float64 xyz, per-point scalar fields, optional CRS);
`write_cloud(path, xyz, fields)` writes atomically, the format chosen by the extension.
Scalar fields (intensity, distance, submap_id, t, ...) survive every format that can hold
them: PCD fields, PLY vertex properties (shown as scalar fields by CloudCompare), LAS standard
dimensions or extra bytes, text and Parquet columns. E57 holds only intensity and colour.

The PCD reader is our own NumPy parser because real files have inconsistent headers (e.g.
``WIDTH 0 HEIGHT 0`` with ``POINTS 240887``); it keeps every field, reads ASCII, binary and
binary_compressed (LZF) data, and reports a truncated or malformed file with its byte offset
or line. Points with non-finite coordinates (PCL's "invalid" points) are dropped with a
`PartialInputWarning` that counts them, unless ``nonfinite="keep"`` or ``"error"``.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import struct
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from toolkit.errors import InputError, PartialInputWarning
from toolkit.io.atomic import atomic_path

log = logging.getLogger(__name__)

CLOUD_EXTENSIONS = (".pcd", ".ply", ".las", ".laz", ".e57", ".xyz", ".txt", ".csv", ".parquet")
_TEXT_EXT = (".xyz", ".txt", ".csv")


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


# ============================================================================ public API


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
    reader = {
        ".pcd": _read_pcd,
        ".ply": _read_ply,
        ".las": _read_las,
        ".laz": _read_las,
        ".e57": _read_e57,
        ".parquet": _read_parquet,
    }.get(ext, _read_text)
    cloud = reader(p)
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
        if ext == ".pcd":
            _write_pcd(tmp, xyz, flds, pcd_data, np.dtype(pcd_xyz_dtype))
        elif ext == ".ply":
            _write_ply(tmp, xyz, flds)
        elif ext in (".las", ".laz"):
            _write_las(tmp, xyz, flds, crs, las_scale)
        elif ext == ".e57":
            _write_e57(tmp, xyz, flds, p)
        elif ext == ".parquet":
            _write_parquet(tmp, xyz, flds)
        else:
            _write_text(tmp, xyz, flds, ext)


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
    if ext in (".las", ".laz"):
        yield from _iter_las(p, chunk_points)
    elif ext == ".parquet":
        from toolkit.io.tables import iter_table_chunks

        for cols in iter_table_chunks(p, chunk_rows=chunk_points):
            yield _cloud_from_columns(cols, p)
    elif ext in _TEXT_EXT:
        if not p.is_file():
            raise InputError(f"{p}: file not found")
        yield from _iter_text(p, chunk_points)
    elif ext == ".pcd":
        if not p.is_file():
            raise InputError(f"{p}: file not found")
        arr = _pcd_records(p, memmap=True)
        for i in range(0, len(arr), chunk_points):
            yield _cloud_from_records(arr[i : i + chunk_points])
    else:
        cloud = read_cloud(p, nonfinite="keep")
        for i in range(0, len(cloud), chunk_points):
            yield cloud.subset(slice(i, i + chunk_points))


def _handle_nonfinite(cloud: Cloud, path: Path, mode: str) -> Cloud:
    if mode not in ("drop", "error", "keep"):
        raise ValueError("nonfinite must be 'drop', 'error' or 'keep'")
    if mode == "keep" or len(cloud) == 0:
        return cloud
    ok = np.isfinite(cloud.xyz).all(axis=1)
    if ok.all():
        return cloud
    first = int(np.flatnonzero(~ok)[0])
    nbad = int((~ok).sum())
    if mode == "error":
        raise InputError(f"{path}: point {first} has non-finite coordinates ({nbad} such points)")
    msg = f"{path}: dropped {nbad} of {len(cloud)} points with non-finite coordinates (first: point {first})"
    warnings.warn(msg, PartialInputWarning, stacklevel=3)
    return cloud.subset(ok)


def _cloud_from_columns(cols: Mapping[str, np.ndarray], path: Path, crs: str | None = None) -> Cloud:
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


def _flatten_fields(fields: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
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


# ============================================================================ PCD

_PCD_TYPES = {
    ("F", 4): "<f4", ("F", 8): "<f8",
    ("I", 1): "<i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
    ("U", 1): "<u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
}  # fmt: skip
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")


def _read_pcd_header(path: Path) -> tuple[dict[str, list[str]], int, int]:
    """Return (header entries, byte offset of the data, number of header lines)."""
    header: dict[str, list[str]] = {}
    with open(path, "rb") as f:
        for lineno in range(1, 1001):
            raw = f.readline(1 << 16)
            if not raw:
                break
            try:
                line = raw.decode("ascii").strip()
            except UnicodeDecodeError:
                raise InputError(
                    f"{path}: line {lineno}: binary data inside the PCD header (no DATA line?)"
                ) from None
            if not line or line.startswith("#"):
                continue
            token, *vals = line.split()
            key = token.upper()
            if key not in _PCD_KEYS:
                if lineno == 1:
                    raise InputError(f"{path}: not a PCD file (line 1 starts with {token[:20]!r})")
                log.debug("%s: line %d: unknown PCD header key %s ignored", path, lineno, key)
                continue
            header[key] = vals
            if key == "DATA":
                return header, f.tell(), lineno
    raise InputError(f"{path}: PCD header has no DATA line")


def _read_pcd(path: Path) -> Cloud:
    return _cloud_from_records(_pcd_records(path))


def _cloud_from_records(arr: np.ndarray) -> Cloud:
    """Cloud from a structured PCD record array (copies, so a memory map can be closed)."""
    n = len(arr)
    xyz = np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64) if n else np.empty((0, 3))
    fields = {
        k: np.array(arr[k]) for k in arr.dtype.names if k not in ("x", "y", "z") and not k.startswith("_pad")
    }
    return Cloud(xyz, fields)


def _pcd_records(path: Path, memmap: bool = False) -> np.ndarray:
    """The points of a PCD file as a structured array (a read-only memory map for binary data)."""
    header, offset, nlines = _read_pcd_header(path)
    names = header.get("FIELDS")
    if not names:
        raise InputError(f"{path}: PCD header has no FIELDS")
    nf = len(names)
    sizes, types = header.get("SIZE"), header.get("TYPE")
    counts = header.get("COUNT", ["1"] * nf)
    if sizes is None or types is None:
        raise InputError(f"{path}: PCD header lacks SIZE or TYPE")
    if not (len(sizes) == len(types) == len(counts) == nf):
        raise InputError(
            f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ ({nf}/{len(sizes)}/{len(types)}/{len(counts)})"
        )
    try:
        sizes_i, counts_i = [int(s) for s in sizes], [int(c) for c in counts]
    except ValueError:
        raise InputError(f"{path}: PCD SIZE/COUNT are not integers ({sizes} / {counts})") from None
    dtype_fields = []
    used: set[str] = set()
    for j, (name, t, s, c) in enumerate(zip(names, types, sizes_i, counts_i, strict=True)):
        code = _PCD_TYPES.get((t.upper(), s))
        if code is None or c < 1:
            raise InputError(f"{path}: PCD field {name!r}: unsupported TYPE {t} SIZE {s} COUNT {c}")
        key = f"_pad{j}" if name == "_" else (name if name not in used else f"{name}_{j}")  # keep duplicates
        used.add(key)
        dtype_fields.append((key, code, (c,)) if c > 1 else (key, code))
    dtype = np.dtype(dtype_fields)
    for c in ("x", "y", "z"):
        if c not in dtype.names:
            raise InputError(f"{path}: PCD has no {c!r} field (FIELDS {' '.join(names)})")

    def header_int(key: str) -> int | None:
        vals = header.get(key)
        if not vals:
            return None
        try:
            return int(vals[0])
        except ValueError:
            raise InputError(f"{path}: PCD {key} is not an integer ({vals[0]!r})") from None

    points, width, height = header_int("POINTS"), header_int("WIDTH"), header_int("HEIGHT")
    n = points if points is not None else (width or 0) * (height if height is not None else 1)
    if width is not None and height is not None and width * height != n:
        log.info("%s: PCD WIDTH*HEIGHT = %d but POINTS = %d; using POINTS", path, width * height, n)
    if n < 0:
        raise InputError(f"{path}: PCD POINTS is negative ({n})")
    kind = (header["DATA"] or ["?"])[0].lower()
    size = path.stat().st_size
    if kind == "ascii":
        arr = _read_pcd_ascii(path, dtype, offset, nlines, n)
    elif kind == "binary":
        need = n * dtype.itemsize
        avail = size - offset
        if points is None and n == 0:
            n = avail // dtype.itemsize
            need = n * dtype.itemsize
        if avail < need:
            raise InputError(
                f"{path}: truncated PCD: {n} points need {need} bytes after the header at offset {offset}, "
                f"file has {avail} (last complete point {avail // dtype.itemsize})"
            )
        if avail > need:
            log.warning("%s: %d bytes after the last PCD point ignored", path, avail - need)
        if memmap and n:
            return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=(n,))
        arr = np.fromfile(path, dtype=dtype, count=n, offset=offset)
    elif kind == "binary_compressed":
        arr = _read_pcd_compressed(path, dtype, offset, n)
    else:
        raise InputError(f"{path}: unknown PCD DATA kind {kind!r} (ascii, binary, binary_compressed)")
    return arr


def _read_pcd_ascii(path: Path, dtype: np.dtype, offset: int, nlines: int, n: int) -> np.ndarray:
    widths = [int(np.prod(dtype[k].shape)) if dtype[k].shape else 1 for k in dtype.names]
    flat = _parse_numeric_block(path, offset, nlines + 1, n, sum(widths), "ASCII PCD")
    arr = np.empty(n, dtype=dtype)
    col = 0
    for k, w in zip(dtype.names, widths, strict=True):
        arr[k] = flat[:, col : col + w].reshape(arr[k].shape)
        col += w
    return arr


def _parse_numeric_block(
    path: Path, offset: int, first_line: int, n: int, ncols: int, what: str
) -> np.ndarray:
    """Parse `n` whitespace-separated rows of `ncols` numbers starting at byte `offset`.

    Blank lines are skipped; anything else that is not `ncols` numbers raises InputError with
    the line number (`first_line` is the number of the line at `offset`).
    """
    import io

    import pandas as pd

    with open(path, "rb") as f:
        f.seek(offset)
        text = f.read()
    if n == 0:
        return np.empty((0, ncols))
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
            if not _is_float(t.decode("utf-8", "replace")):
                raise InputError(
                    f"{path}: line {first_line + i}: not a number ({t[:30].decode('utf-8', 'replace')!r})"
                )
        count += 1
    if ok and count == n:
        return arr
    raise InputError(f"{path}: truncated {what}: header says {n} rows, found {count}")


def _read_pcd_compressed(path: Path, dtype: np.dtype, offset: int, n: int) -> np.ndarray:
    with open(path, "rb") as f:
        f.seek(offset)
        head = f.read(8)
        if len(head) < 8:
            raise InputError(f"{path}: truncated binary_compressed PCD: no size words at offset {offset}")
        csize, usize = struct.unpack("<II", head)
        data = f.read(csize)
    if len(data) < csize:
        raise InputError(
            f"{path}: truncated binary_compressed PCD: {csize} compressed bytes expected at offset {offset + 8}, "
            f"found {len(data)}"
        )
    if usize != n * dtype.itemsize:
        raise InputError(
            f"{path}: binary_compressed PCD holds {usize} bytes, {n} points need {n * dtype.itemsize}"
        )
    try:
        raw = lzf_decompress(data, usize)
    except ValueError as exc:
        raise InputError(f"{path}: corrupt LZF data after offset {offset + 8}: {exc}") from exc
    arr = np.empty(n, dtype=dtype)
    pos = 0
    for k in dtype.names:  # field-major (structure of arrays) layout
        sub = dtype[k]
        nbytes = n * sub.itemsize
        arr[k] = np.frombuffer(
            raw, dtype=sub.base, count=n * max(1, int(np.prod(sub.shape))), offset=pos
        ).reshape(arr[k].shape)
        pos += nbytes
    return arr


def lzf_decompress(data: bytes, out_size: int) -> bytes:
    """Decompress an LZF block (liblzf format, as used by PCD binary_compressed)."""
    out = bytearray(out_size)
    ip, op, n_in = 0, 0, len(data)
    while ip < n_in:
        ctrl = data[ip]
        ip += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            length = ctrl + 1
            if ip + length > n_in or op + length > out_size:
                raise ValueError(f"literal run overruns the buffer at input byte {ip - 1}")
            out[op : op + length] = data[ip : ip + length]
            ip += length
            op += length
        else:  # back reference
            length = ctrl >> 5
            if length == 7:
                if ip >= n_in:
                    raise ValueError("truncated back reference")
                length += data[ip]
                ip += 1
            if ip >= n_in:
                raise ValueError("truncated back reference")
            ref = op - ((ctrl & 0x1F) << 8) - data[ip] - 1
            ip += 1
            length += 2
            if ref < 0 or op + length > out_size:
                raise ValueError(f"back reference out of range at input byte {ip - 2}")
            if ref + length <= op:
                out[op : op + length] = out[ref : ref + length]
            else:  # overlapping copy repeats the pattern
                for k in range(length):
                    out[op + k] = out[ref + k]
            op += length
    if op != out_size:
        raise ValueError(f"decompressed {op} bytes, expected {out_size}")
    return bytes(out)


def lzf_compress(raw: bytes) -> bytes:
    """LZF-encode `raw` (runs of one repeated byte become back references, the rest literals).

    The output is valid liblzf data readable by PCL and Open3D. Byte runs (e.g. zero-filled
    fields) compress well; other data grows by 1/32.
    """
    buf = np.frombuffer(raw, dtype=np.uint8)
    n = len(buf)
    if n == 0:
        return b""
    # runs of identical bytes, coded as literal (first byte) + back reference of distance 1
    change = np.flatnonzero(np.diff(buf) != 0) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [n]]))
    parts: list[bytes] = []
    lit_start = 0
    for s, ln in zip(starts[lengths >= 8].tolist(), lengths[lengths >= 8].tolist(), strict=True):
        _lzf_literals(parts, raw, lit_start, s + 1)
        rest = ln - 1
        while rest >= 3:
            take = min(rest, 264)  # max back-reference length
            if rest - take in (1, 2):
                take = rest - 3
            enc = take - 2
            if enc < 7:
                parts.append(bytes([enc << 5, 0]))
            else:
                parts.append(bytes([7 << 5, enc - 7, 0]))
            rest -= take
        lit_start = s + ln - rest
    _lzf_literals(parts, raw, lit_start, n)
    return b"".join(parts)


def _lzf_literals(parts: list[bytes], raw: bytes, start: int, stop: int) -> None:
    for i in range(start, stop, 32):
        j = min(i + 32, stop)
        parts.append(bytes([j - i - 1]))
        parts.append(raw[i:j])


def _pcd_type(a: np.ndarray) -> tuple[str, int, np.ndarray]:
    if a.dtype == np.bool_:
        a = a.astype(np.uint8)
    kind = a.dtype.kind
    if kind == "f":
        a = a.astype("<f8" if a.dtype.itemsize > 4 else "<f4")
        return "F", a.dtype.itemsize, a
    if kind in "iu":
        a = a.astype(f"<{kind}{a.dtype.itemsize}")
        return ("I" if kind == "i" else "U"), a.dtype.itemsize, a
    raise ValueError(f"cannot store a {a.dtype} field in a PCD file")


def _write_pcd(
    path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], data: str, xyz_dtype: np.dtype
) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError("pcd_data must be ascii, binary or binary_compressed")
    n = len(xyz)
    if xyz_dtype not in (np.float32, np.float64):
        raise ValueError("pcd_xyz_dtype must be float32 or float64")
    xyz_code = "<f4" if xyz_dtype == np.float32 else "<f8"
    cols: list[tuple[str, str, np.ndarray]] = [
        (c, "F", xyz[:, i].astype(xyz_code)) for i, c in enumerate("xyz")
    ]
    for k, v in fields.items():
        if " " in k or not k:
            raise ValueError(f"PCD field names cannot be empty or contain spaces: {k!r}")
        t, _, v2 = _pcd_type(v)
        cols.append((k, t, v2.reshape(n, -1) if v2.ndim > 1 else v2))
    counts = [int(np.prod(v.shape[1:])) if v.ndim > 1 else 1 for _, _, v in cols]
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n"
        f"FIELDS {' '.join(c[0] for c in cols)}\nSIZE {' '.join(str(c[2].dtype.itemsize) for c in cols)}\n"
        f"TYPE {' '.join(c[1] for c in cols)}\nCOUNT {' '.join(map(str, counts))}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        if data == "binary":
            dtype = np.dtype(
                [
                    (k, v.dtype.str, (c,)) if c > 1 else (k, v.dtype.str)
                    for (k, _, v), c in zip(cols, counts, strict=True)
                ]
            )
            arr = np.empty(n, dtype=dtype)
            for k, _, v in cols:
                arr[k] = v
            arr.tofile(f)
        elif data == "binary_compressed":
            raw = b"".join(np.ascontiguousarray(v).tobytes() for _, _, v in cols)
            comp = lzf_compress(raw)
            f.write(struct.pack("<II", len(comp), len(raw)))
            f.write(comp)
        elif n:
            flat: dict[str, np.ndarray] = {}
            for k, _, v in cols:
                v2 = v.reshape(n, -1)
                for j in range(v2.shape[1]):
                    flat[f"{k}.{j}"] = v2[:, j]
            opts = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
            pacsv.write_csv(pa.table(flat), f, write_options=opts)


# ============================================================================ PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip
_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}  # fmt: skip


def _read_ply(path: Path) -> Cloud:
    with open(path, "rb") as f:
        magic = f.readline(64)
        if magic.strip() != b"ply":
            raise InputError(f"{path}: not a PLY file (no 'ply' magic on line 1)")
        fmt = None
        elements: list[tuple[str, int, list[tuple[str, str]]]] = []
        nlines = 1
        while True:
            raw = f.readline(1 << 16)
            nlines += 1
            if not raw:
                raise InputError(f"{path}: PLY header has no end_header")
            try:
                line = raw.decode("ascii").strip()
            except UnicodeDecodeError:
                raise InputError(f"{path}: line {nlines}: binary data inside the PLY header") from None
            parts = line.split()
            if not parts or parts[0] in ("comment", "obj_info"):
                continue
            if parts[0] == "end_header":
                break
            if parts[0] == "format":
                fmt = parts[1] if len(parts) > 1 else None
            elif parts[0] == "element" and len(parts) == 3:
                try:
                    elements.append((parts[1], int(parts[2]), []))
                except ValueError:
                    raise InputError(f"{path}: line {nlines}: bad element count {parts[2]!r}") from None
            elif parts[0] == "property" and elements:
                if parts[1] == "list":
                    elements[-1][2].append((parts[-1], "list"))
                elif len(parts) == 3 and parts[1] in _PLY_TYPES:
                    elements[-1][2].append((parts[2], _PLY_TYPES[parts[1]]))
                else:
                    raise InputError(f"{path}: line {nlines}: unsupported PLY property {line!r}")
            else:
                raise InputError(f"{path}: line {nlines}: unexpected PLY header line {line!r}")
        offset = f.tell()
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unknown PLY format {fmt!r}")
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise InputError(f"{path}: PLY has no vertex element")
    vi = names.index("vertex")
    _, n, props = elements[vi]
    if any(t == "list" for _, t in props):
        raise InputError(f"{path}: PLY vertex element has list properties (not a point cloud)")
    order = "<" if fmt != "binary_big_endian" else ">"
    dtype = np.dtype([(name, order + t) for name, t in props])
    if fmt == "ascii":
        skip = sum(e[1] for e in elements[:vi])
        arr = _read_ply_ascii(path, dtype, offset, nlines, skip, n)
    else:
        for name_e, cnt, pr in elements[:vi]:
            if any(t == "list" for _, t in pr):
                raise InputError(f"{path}: PLY element {name_e!r} before the vertices has list properties")
            offset += cnt * np.dtype([(p, order + t) for p, t in pr]).itemsize
        avail = path.stat().st_size - offset
        if avail < n * dtype.itemsize:
            raise InputError(
                f"{path}: truncated PLY: {n} vertices need {n * dtype.itemsize} bytes at offset {offset}, "
                f"file has {avail}"
            )
        arr = np.fromfile(path, dtype=dtype, count=n, offset=offset)
    for c in ("x", "y", "z"):
        if c not in dtype.names:
            raise InputError(f"{path}: PLY vertices have no {c!r} property")
    xyz = np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64) if n else np.empty((0, 3))
    fields: dict[str, np.ndarray] = {}
    for k in dtype.names:
        if k in ("x", "y", "z"):
            continue
        name = k[7:] if k.startswith("scalar_") and k[7:] and k[7:] not in dtype.names else k
        fields[name] = np.ascontiguousarray(arr[k]).astype(arr[k].dtype.newbyteorder("="))
    return Cloud(xyz, fields)


def _read_ply_ascii(path: Path, dtype: np.dtype, offset: int, nlines: int, skip: int, n: int) -> np.ndarray:
    with open(path, "rb") as f:
        f.seek(offset)
        for _ in range(skip):
            f.readline()
        offset = f.tell()
    flat = _parse_numeric_block(path, offset, nlines + 1 + skip, n, len(dtype.names), "ASCII PLY")
    arr = np.empty(n, dtype=dtype)
    for j, k in enumerate(dtype.names):
        arr[k] = flat[:, j]
    return arr


def _write_ply(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray]) -> None:
    n = len(xyz)
    cols: list[tuple[str, np.ndarray]] = [(c, xyz[:, i]) for i, c in enumerate("xyz")]
    for k, v in _flatten_fields(fields).items():
        if " " in k:
            raise ValueError(f"PLY property names cannot contain spaces: {k!r}")
        if v.dtype == np.bool_:
            v = v.astype(np.uint8)
        code = v.dtype.str[1:]
        if code not in _NP_TO_PLY:  # 64-bit integers, float16, ...: nearest PLY type
            if v.dtype.kind in "iu" and len(v) and np.abs(v).max() < 2**31:
                v = v.astype(np.int32)
            else:
                v = v.astype(np.float64)
            code = v.dtype.str[1:]
        cols.append((k, v))
    dtype = np.dtype([(k, "<" + v.dtype.str[1:]) for k, v in cols])
    arr = np.empty(n, dtype=dtype)
    for k, v in cols:
        arr[k] = v
    header = [
        "ply",
        "format binary_little_endian 1.0",
        "comment written by mirrorlidar",
        f"element vertex {n}",
    ]
    header += [f"property {_NP_TO_PLY[dtype[k].str[1:]]} {k}" for k, _ in cols]
    header.append("end_header")
    with open(path, "wb") as f:
        f.write(("\n".join(header) + "\n").encode("ascii"))
        arr.tofile(f)


# ============================================================================ LAS / LAZ

_LAS_STANDARD = {
    "intensity",
    "classification",
    "t",
    "red",
    "green",
    "blue",
    "return_number",
    "number_of_returns",
}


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
        # "scalar_<dim>" holds a field whose name is a standard dimension it does not fit (see _write_las)
        name = k[7:] if k.startswith("scalar_") and (k[7:] in dims or k[7:] == "t") else k
        fields[name] = np.asarray(points[k])  # type: ignore[index]
    return fields


_LAS_MIN_RECORD = {0: 20, 1: 28, 2: 26, 3: 34, 4: 57, 5: 63, 6: 30, 7: 36, 8: 38, 9: 59, 10: 67}


def _check_las_header(path: Path) -> None:
    """Validate the LAS public header block before laspy sees it (garbage can make it hang)."""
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
    if not compressed and offset + n * reclen > size:
        raise InputError(
            f"{path}: truncated LAS: {n} points of {reclen} bytes need {offset + n * reclen} bytes, file has {size}"
        )


def _read_las(path: Path) -> Cloud:
    import laspy

    _check_las_header(path)
    try:
        las = laspy.read(path)
    except (laspy.errors.LaspyException, ValueError, OSError, EOFError) as exc:
        raise InputError(f"{path}: not a readable LAS/LAZ file ({_first_line(exc)})") from exc
    try:
        crs = _crs_string(las.header.parse_crs())
    except Exception as exc:  # a malformed CRS VLR should not hide the points
        log.warning("%s: CRS record unreadable (%s); CRS ignored", path, exc)
        crs = None
    xyz = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)]).astype(np.float64)
    extra = list(las.point_format.extra_dimension_names)
    return Cloud(xyz, _las_fields(las, extra, las.point_format), crs)


def _iter_las(path: Path, chunk: int) -> Iterator[Cloud]:
    import laspy

    if not path.is_file():
        raise InputError(f"{path}: file not found")
    _check_las_header(path)
    try:
        reader = laspy.open(path)
    except (laspy.errors.LaspyException, ValueError, OSError, EOFError) as exc:
        raise InputError(f"{path}: not a readable LAS/LAZ file ({_first_line(exc)})") from exc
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
        except (laspy.errors.LaspyException, ValueError, OSError, EOFError) as exc:
            raise InputError(f"{path}: corrupt LAS/LAZ point data ({_first_line(exc)})") from exc


def _write_las(
    path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], crs: str | None, scale: float
) -> None:
    import laspy

    fields = _flatten_fields(fields)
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


# ============================================================================ E57


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else type(exc).__name__


def _read_e57(path: Path) -> Cloud:
    import pye57

    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:  # libE57 raises its own exception types
        raise InputError(f"{path}: not a readable E57 file ({_first_line(exc)})") from exc
    try:
        xyzs, fields = [], {}
        per_scan: list[dict[str, np.ndarray]] = []
        for i in range(e57.scan_count):
            hdr = e57.get_header(i)
            has = set(hdr.point_fields)
            data = e57.read_scan(
                i,
                intensity="intensity" in has,
                colors="colorRed" in has,
                transform=True,
                ignore_missing_fields=True,
            )
            xyzs.append(np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]]))
            scan_fields = {}
            if "intensity" in data:
                scan_fields["intensity"] = np.asarray(data["intensity"])
            for src, dst in (("colorRed", "red"), ("colorGreen", "green"), ("colorBlue", "blue")):
                if src in data:
                    scan_fields[dst] = np.asarray(data[src])
            if e57.scan_count > 1:
                scan_fields["scan_index"] = np.full(len(xyzs[-1]), i, dtype=np.int32)
            per_scan.append(scan_fields)
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"{path}: corrupt E57 data ({_first_line(exc)})") from exc
    finally:
        e57.close()
    if not xyzs:
        return Cloud(np.empty((0, 3)))
    common = set.intersection(*(set(s) for s in per_scan))
    for k in sorted(common):
        fields[k] = np.concatenate([s[k] for s in per_scan])
    return Cloud(np.concatenate(xyzs).astype(np.float64), fields)


def _write_e57(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], final: Path) -> None:
    import pye57

    if len(xyz) == 0:
        raise ValueError("cannot write an empty E57 scan")
    center = np.round((xyz.min(axis=0) + xyz.max(axis=0)) / 2.0, 3)
    rel = xyz - center  # pye57 stores single-precision coordinates: keep them small, pose adds centre
    data: dict[str, np.ndarray] = {
        "cartesianX": np.ascontiguousarray(rel[:, 0]),
        "cartesianY": np.ascontiguousarray(rel[:, 1]),
        "cartesianZ": np.ascontiguousarray(rel[:, 2]),
    }
    dropped = []
    for k, v in fields.items():
        if k == "intensity":
            data["intensity"] = np.ascontiguousarray(v, dtype=np.float32)
        elif k in ("red", "green", "blue") and all(c in fields for c in ("red", "green", "blue")):
            data["color" + k.capitalize()] = np.ascontiguousarray(np.clip(v, 0, 255), dtype=np.uint8)
        else:
            dropped.append(k)
    if dropped:
        log.warning(
            "%s: E57 holds only intensity and colour; fields not written: %s", final, ", ".join(dropped)
        )
    e57 = pye57.E57(str(path), mode="w")
    try:
        e57.write_scan_raw(data, name="mirrorlidar", rotation=np.array([1.0, 0, 0, 0]), translation=center)
    finally:
        e57.close()


# ============================================================================ Parquet


def _read_parquet(path: Path) -> Cloud:
    from toolkit.io.tables import read_table

    return _cloud_from_columns(read_table(path), path)


def _write_parquet(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from toolkit.io.tables import _ordered

    cols = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2], **_flatten_fields(fields)}
    names = _ordered(list(cols))
    pq.write_table(pa.table({k: cols[k] for k in names}), path, row_group_size=1_000_000, compression="zstd")


# ============================================================================ text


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
    numeric = all(_is_float(s) for s in tokens)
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


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def _iter_text(path: Path, chunk: int) -> Iterator[Cloud]:
    import pandas as pd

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
                c = _cloud_from_columns(cols, path)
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
            if len(toks) != ncol or not all(_is_float(t.strip()) for t in toks):
                return nheader + 1 + i
    return None


def _read_text(path: Path) -> Cloud:
    parts = list(_iter_text(path, 2_000_000))
    if not parts:
        names, *_ = _text_layout(path)
        return Cloud(np.empty((0, 3)), {n: np.empty(0) for n in names if n.lower() not in ("x", "y", "z")})
    if len(parts) == 1:
        return parts[0]
    return Cloud(
        np.concatenate([p.xyz for p in parts]),
        {k: np.concatenate([p.fields[k] for p in parts]) for k in parts[0].fields},
    )


def _write_text(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], ext: str) -> None:
    import pyarrow as pa
    import pyarrow.csv as pacsv

    flat = _flatten_fields(fields)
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


__all__ = ["CLOUD_EXTENSIONS", "Cloud", "iter_cloud_chunks", "read_cloud", "write_cloud", "write_cloud_obj"]
