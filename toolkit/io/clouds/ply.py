"""PLY point clouds (vertex element only): ascii and binary, every vertex property kept."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.lib.recfunctions import structured_to_unstructured

from toolkit.errors import InputError
from toolkit.io.clouds.ascii_block import parse_numeric_block
from toolkit.io.clouds.base import Cloud, check_claim, check_points, flatten_fields

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}  # fmt: skip


_NP_TO_PLY = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint",
              "f4": "float", "f8": "double"}  # fmt: skip


def read(path: Path) -> Cloud:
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
    for name_e, cnt, _ in elements:
        check_points(path, cnt, f"PLY element {name_e!r} count")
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
        # a row is at least its newline: no more rows to skip than bytes in the file
        check_claim(path, f"ASCII PLY: {skip} rows before the vertices", skip, path.stat().st_size - offset, offset)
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
    # A view of the file's x, y, z when they are float64 side by side (no copy of the points;
    # column_stack + astype made two), else one converting copy.
    xyz = structured_to_unstructured(arr[["x", "y", "z"]], dtype=np.float64) if n else np.empty((0, 3))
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
    flat = parse_numeric_block(path, offset, nlines + 1 + skip, n, len(dtype.names), "ASCII PLY")
    arr = np.empty(n, dtype=dtype)
    for j, k in enumerate(dtype.names):
        arr[k] = flat[:, j]
    return arr


def write(path: Path, xyz: np.ndarray, fields: dict[str, np.ndarray]) -> None:
    n = len(xyz)
    cols: list[tuple[str, np.ndarray]] = [(c, xyz[:, i]) for i, c in enumerate("xyz")]
    for k, v in flatten_fields(fields).items():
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
