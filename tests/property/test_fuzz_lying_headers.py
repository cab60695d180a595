"""Fuzzing the cloud readers with headers that lie about sizes (issue 18).

Any count, size or compressed-size word in a PCD, PLY or LAS/LAZ header, with a small body:
the reader either returns a cloud that the file's bytes can hold or raises InputError — never
another exception — and (PCD, PLY: NumPy and liblzf allocations are traced by tracemalloc) it
never allocates more than a few MB for a file of a few hundred bytes.
"""

from __future__ import annotations

import os
import struct
import tempfile
import tracemalloc
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from toolkit.errors import InputError
from toolkit.io.clouds import read_cloud, write_cloud

_DEEP = int(os.environ.get("MIRRORLIDAR_FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=_DEEP or 80, deadline=None, derandomize=not _DEEP, database=None,
                suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
WORK = Path(tempfile.mkdtemp(prefix="mirrorlidar-fuzz-headers-"))
PEAK_LIMIT = 16 << 20  # bytes: generous for a < 1 kB file, far below any lie worth the name

# header numbers from tiny to absurd, the edges of 32 and 64 bits included
big = st.one_of(st.integers(0, 64), st.sampled_from([2**31 - 1, 2**31, 2**32 - 1, 2**32, 2**40, 10**12, 2**63 - 1]),
                st.integers(0, 2**64 - 1))  # fmt: skip


def _warm_up() -> None:
    """Read one good file of each kind first, so imports (pandas, pyarrow) are not traced."""
    xyz = np.random.default_rng(0).uniform(0, 5, (50, 3))
    for name, kw in (("w.ply", {}), ("wa.pcd", {"pcd_data": "ascii"}), ("wb.pcd", {"pcd_data": "binary"}),
                     ("wc.pcd", {"pcd_data": "binary_compressed"})):  # fmt: skip
        write_cloud(WORK / name, xyz, {"i": xyz[:, 0]}, **kw)
        read_cloud(WORK / name)


def _read_bounded(path: Path):
    """read_cloud(path) with its traced peak allocation; InputError is returned, not raised."""
    if not (WORK / "wc.pcd").exists():
        _warm_up()
    tracemalloc.start()
    try:
        try:
            out = read_cloud(path, nonfinite="keep")
        except InputError as exc:
            out = exc
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return out, peak


@FUZZ
@given(st.sampled_from(["ascii", "binary", "binary_compressed"]), big, big, big,
       st.integers(0, 2**32 - 1), st.one_of(st.none(), st.integers(0, 2**32 - 1)), st.binary(max_size=200))  # fmt: skip
def test_pcd_any_header_numbers(kind, points, width, count, csize, usize, body):
    if usize is None:  # the dangerous lie: a size word that agrees with POINTS (4 GB from 174 bytes)
        points, count, usize = points % (2**28), 1, (points % (2**28)) * 16
    head = ("VERSION 0.7\nFIELDS x y z i\nSIZE 4 4 4 4\nTYPE F F F F\n"
            f"COUNT 1 1 1 {count}\nWIDTH {width}\nHEIGHT 1\nPOINTS {points}\nDATA {kind}\n").encode()
    if kind == "binary_compressed":
        body = struct.pack("<II", csize, usize) + body
    p = WORK / "h.pcd"
    p.write_bytes(head + body)
    out, peak = _read_bounded(p)
    assert peak < PEAK_LIMIT, (peak, points, count, csize, usize)
    if not isinstance(out, InputError):  # 16 bytes a point, and LZF expands at most 88x
        assert len(out) * 16 <= 88 * p.stat().st_size


@FUZZ
@given(st.sampled_from(["ascii", "binary_little_endian", "binary_big_endian"]), big, big,
       st.binary(max_size=200))  # fmt: skip
def test_ply_any_element_counts(fmt, n_before, n_vertex, body):
    head = (f"ply\nformat {fmt} 1.0\nelement face {n_before}\nproperty int a\nelement vertex {n_vertex}\n"
            "property float x\nproperty float y\nproperty float z\nend_header\n").encode()  # fmt: skip
    p = WORK / "h.ply"
    p.write_bytes(head + body)
    out, peak = _read_bounded(p)
    assert peak < PEAK_LIMIT, (peak, n_before, n_vertex)
    if not isinstance(out, InputError):
        assert len(out) <= len(body)


@settings(max_examples=_DEEP or 25, deadline=None, derandomize=not _DEEP, database=None,
          suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
@given(st.sampled_from([".las", ".laz"]), st.integers(0, 2**32 - 1), big)
def test_las_any_point_counts(ext, legacy, count64):
    p, good = WORK / f"h{ext}", WORK / f"good{ext}"
    if not good.exists():
        write_cloud(good, np.random.default_rng(0).uniform(0, 5, (300, 3)))
    b = bytearray(good.read_bytes())
    struct.pack_into("<I", b, 107, legacy)
    struct.pack_into("<Q", b, 247, count64 % 2**64)
    p.write_bytes(bytes(b))
    try:
        cloud = read_cloud(p)
    except InputError:
        return
    assert len(cloud) <= 300 and len(cloud) in (count64, legacy)  # never more points than the data hold
