"""PCD (PCL's point-cloud format): ascii, binary and binary_compressed (LZF), every field kept.

Why the header parser and the record layout are ours: Open3D and pypcd4 read the well-formed
files (tests/io/test_clouds.py checks every real PCD against both), and both read the real
Mid-40 file's ``WIDTH 0 HEIGHT 0`` header, but on the files a reader of untrusted input must
handle they give silent wrong answers or allocate by the header: a truncated binary PCD of 100
points comes back as 60 points from pypcd4 and as an empty cloud with a printed warning from
Open3D; pypcd4 sizes its reads and its LZF buffer from the header words; duplicate field names
make pypcd4's dtype fail and ``_`` padding becomes random names; neither names the byte offset
of a problem. So every size here is checked against the file (issue 18) before NumPy maps or
reads the records (`np.memmap` / `np.fromfile`); the LZF codec is liblzf (`lzf_codec`).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from toolkit.errors import InputError
from toolkit.io.clouds.ascii_block import parse_numeric_block
from toolkit.io.clouds.base import Cloud, check_claim, check_points
from toolkit.io.clouds.lzf_codec import LZF_MAX_RATIO, lzf_compress, lzf_decompress, lzf_max_size

log = logging.getLogger(__name__)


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


def read(path: Path) -> Cloud:
    return cloud_from_records(pcd_records(path))


def iter_chunks(path: Path, chunk_points: int) -> Iterator[Cloud]:
    """Stream a PCD in pieces; binary data through a read-only memory map."""
    arr = pcd_records(path, memmap=True)
    for i in range(0, len(arr), chunk_points):
        yield cloud_from_records(arr[i : i + chunk_points])


def cloud_from_records(arr: np.ndarray) -> Cloud:
    """Cloud from a structured PCD record array (copies, so a memory map can be closed)."""
    n = len(arr)
    xyz = np.column_stack([arr["x"], arr["y"], arr["z"]]).astype(np.float64) if n else np.empty((0, 3))
    fields = {
        k: np.array(arr[k]) for k in arr.dtype.names if k not in ("x", "y", "z") and not k.startswith("_pad")
    }
    return Cloud(xyz, fields)


def pcd_records(path: Path, memmap: bool = False) -> np.ndarray:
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
    size = path.stat().st_size
    record = sum(s * c for s, c in zip(sizes_i, counts_i, strict=True))
    if record > size:  # one point must fit in the file: checked before NumPy sizes a dtype by it
        raise InputError(
            f"{path}: PCD SIZE x COUNT make a {record}-byte point, larger than the {size}-byte file"
        )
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
    check_points(path, n, "PCD POINTS" if points is not None else "PCD WIDTH x HEIGHT")
    kind = (header["DATA"] or ["?"])[0].lower()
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
    flat = parse_numeric_block(path, offset, nlines + 1, n, sum(widths), "ASCII PCD")
    arr = np.empty(n, dtype=dtype)
    col = 0
    for k, w in zip(dtype.names, widths, strict=True):
        arr[k] = flat[:, col : col + w].reshape(arr[k].shape)
        col += w
    return arr


def _read_pcd_compressed(path: Path, dtype: np.dtype, offset: int, n: int) -> np.ndarray:
    avail = path.stat().st_size - offset
    if avail < 8:
        raise InputError(f"{path}: truncated binary_compressed PCD: no size words at offset {offset}")
    with open(path, "rb") as f:
        f.seek(offset)
        csize, usize = struct.unpack("<II", f.read(8))  # avail >= 8: checked above
        # both size words are checked before anything is allocated for them: the compressed
        # bytes must be in the file, and LZF cannot expand them beyond LZF_MAX_RATIO
        check_claim(path, "binary_compressed PCD data", csize, avail - 8, offset + 8)
        if usize != n * dtype.itemsize:
            raise InputError(
                f"{path}: binary_compressed PCD holds {usize} bytes, {n} points need {n * dtype.itemsize}"
            )
        if usize > lzf_max_size(csize):
            raise InputError(
                f"{path}: binary_compressed PCD claims {usize} bytes from {csize} LZF bytes at offset {offset + 8}; "
                f"LZF expands at most {LZF_MAX_RATIO}x ({lzf_max_size(csize)} bytes)"
            )
        data = f.read(csize)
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


def write(
    path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray], data: str, xyz_dtype: np.dtype
) -> None:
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
            import pyarrow as pa  # only for ASCII data: binary PCD I/O needs neither pyarrow nor pandas
            import pyarrow.csv as pacsv

            flat: dict[str, np.ndarray] = {}
            for k, _, v in cols:
                v2 = v.reshape(n, -1)
                for j in range(v2.shape[1]):
                    flat[f"{k}.{j}"] = v2[:, j]
            opts = pacsv.WriteOptions(include_header=False, delimiter=" ", quoting_style="none")
            pacsv.write_csv(pa.table(flat), f, write_options=opts)
