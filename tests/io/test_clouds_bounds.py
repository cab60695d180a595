"""Lying headers (issue 18): every header-sized allocation is checked against the file first.

Each bad file is generated here. The big claims are read in a subprocess that reports its own
peak RSS (resource.getrusage), which must stay far below the claim (< 1 GiB).
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.clouds import lzf_compress, lzf_decompress, read_cloud, write_cloud
from toolkit.io.clouds.lzf_codec import LZF_MAX_RATIO

GIB = 1 << 30


def _pcd(path: Path, lines: list[str], body: bytes) -> Path:
    path.write_bytes(("\n".join(["VERSION 0.7", *lines]) + "\n").encode() + body)
    return path


def _read_in_subprocess(path: Path) -> tuple[str, int]:
    """(error type and message, peak RSS in bytes) of read_cloud(path) in a fresh interpreter."""
    code = (
        "import json, resource, sys\n"
        "from toolkit.io.clouds import read_cloud\n"
        "try:\n"
        f"    read_cloud({str(path)!r}); err = 'no error'\n"
        "except Exception as exc:\n"
        "    err = type(exc).__name__ + ': ' + str(exc)\n"
        # VmHWM is this process's own peak; ru_maxrss would carry the forking parent's across exec
        "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM:')]\n"
        "peak = int(hwm[0].split()[1]) if hwm else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print(json.dumps([err, peak * 1024]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    err, rss = json.loads(out.stdout.strip().splitlines()[-1])
    return err, int(rss)


def _assert_one_line_input_error(err: str, *needles: str) -> None:
    assert err.startswith("InputError: "), err
    assert "\n" not in err
    for s in needles:
        assert s in err, err


@pytest.mark.slow
def test_pcd_count_1e12_is_a_one_line_error(tmp_path):
    p = _pcd(tmp_path / "count.pcd", ["FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1000000000000 1 1",
                                       "WIDTH 1", "HEIGHT 1", "POINTS 1", "DATA binary"], b"\0" * 12)  # fmt: skip
    err, rss = _read_in_subprocess(p)
    _assert_one_line_input_error(err, "count.pcd", "4000000000008-byte point")
    assert rss < GIB


@pytest.mark.slow
def test_174_byte_binary_compressed_pcd_claiming_4_gb(tmp_path):
    n = 4 * GIB // 12
    head = ("\n".join(["VERSION 0.7", "FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", f"WIDTH {n}",
                       "HEIGHT 1", f"POINTS {n}", "DATA binary_compressed"]) + "\n").encode()  # fmt: skip
    csize = 174 - len(head) - 8
    p = tmp_path / "bomb.pcd"
    p.write_bytes(head + struct.pack("<II", csize, n * 12) + b"\x1f" * csize)
    assert p.stat().st_size == 174
    err, rss = _read_in_subprocess(p)
    _assert_one_line_input_error(err, "bomb.pcd", f"claims {n * 12} bytes from {csize} LZF bytes", "88x")
    assert rss < GIB


def test_pcd_compressed_size_word_beyond_the_file(tmp_path):
    raw = np.arange(12, dtype="<f4").tobytes()
    comp = lzf_compress(raw)
    body = struct.pack("<II", 0xFFFFFFF0, len(raw)) + comp
    p = _pcd(tmp_path / "c.pcd", ["FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", "POINTS 4",
                                   "DATA binary_compressed"], body)  # fmt: skip
    with pytest.raises(InputError, match=r"c.pcd: binary_compressed PCD data needs 4294967280 bytes after offset"):
        read_cloud(p)


def test_pcd_compressed_without_size_words(tmp_path):
    p = _pcd(tmp_path / "w.pcd", ["FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", "POINTS 1",
                                   "DATA binary_compressed"], b"\0" * 7)  # fmt: skip
    with pytest.raises(InputError, match=r"w.pcd: truncated binary_compressed PCD: no size words at offset \d+"):
        read_cloud(p)


@pytest.mark.parametrize(
    ("kind", "points"), [("binary", 10**9), ("ascii", 10**9), ("binary", 2**40), ("binary_compressed", 2**33)]
)
def test_pcd_point_counts_beyond_the_file_or_the_format(tmp_path, kind, points):
    p = _pcd(tmp_path / "n.pcd", ["FIELDS x y z", "SIZE 4 4 4", "TYPE F F F", "COUNT 1 1 1", f"POINTS {points}",
                                   f"DATA {kind}"], b"1 2 3\n" if kind == "ascii" else b"\0" * 20)  # fmt: skip
    with pytest.raises(InputError, match=r"n.pcd: (PCD POINTS = \d+ exceeds the limit|.* needs? \d+ bytes after)"):
        read_cloud(p)


def test_lzf_ratio_cap_is_checked_before_allocating():
    comp = lzf_compress(b"\0" * 10_000)
    assert lzf_decompress(comp, 10_000) == b"\0" * 10_000  # a real stream near the cap still works
    with pytest.raises(ValueError, match=f"at most {LZF_MAX_RATIO}x"):
        lzf_decompress(b"\x00a", 2 * LZF_MAX_RATIO + 1)
    # the cap is the format's: the best LZF stream there is stays under it
    assert 10_000 / len(comp) <= LZF_MAX_RATIO


@pytest.mark.slow
def test_lzf_a_megabyte_expanding_to_96_mib(tmp_path):
    # issue 18: 1 MB of LZF expanding to 96 MB took 11 s in the former hand-written decoder; it is
    # liblzf's now. Only the result is asserted here: speed is not a unit test's business.
    raw = (np.arange(24 * 2**20, dtype=np.uint32) // 4096).astype("<u4").tobytes()  # 96 MiB, runs
    comp = lzf_compress(raw)
    assert len(comp) < 2**21
    assert lzf_decompress(comp, len(raw)) == raw


def test_ply_vertex_count_beyond_the_file_and_ascii_skip(tmp_path):
    p = tmp_path / "v.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\n"
                  b"property float y\nproperty float z\nend_header\n" + b"\0" * 12)  # fmt: skip
    # 4e9 is below the 32-bit count limit: it is the file size that refuses it
    with pytest.raises(InputError, match="v.ply: truncated PLY: 4000000000 vertices need 48000000000 bytes"):
        read_cloud(p)
    q = tmp_path / "a.ply"
    q.write_bytes(b"ply\nformat ascii 1.0\nelement face 3000000000\nproperty int a\nelement vertex 1\n"
                  b"property float x\nproperty float y\nproperty float z\nend_header\n1\n1 2 3\n")  # fmt: skip
    with pytest.raises(InputError, match=r"a.ply: ASCII PLY: 3000000000 rows before the vertices needs"):
        read_cloud(q)


def _laz_with_count(tmp_path: Path, name: str, count: int) -> Path:
    p = tmp_path / name
    rng = np.random.default_rng(1)
    write_cloud(p, rng.uniform(0, 10, (500, 3)), {"intensity": rng.integers(0, 255, 500)})
    b = bytearray(p.read_bytes())
    assert b[:4] == b"LASF" and b[25] == 4  # LAS 1.4 written by laspy
    struct.pack_into("<I", b, 107, min(count, 2**32 - 1) if count < 2**32 else 0)  # legacy count
    struct.pack_into("<Q", b, 247, count)  # LAS 1.4 64-bit count
    p.write_bytes(bytes(b))
    return p


@pytest.mark.slow
@pytest.mark.parametrize("count", [50_000_000, 2**40])
def test_laz_header_count_lies(tmp_path, count):
    p = _laz_with_count(tmp_path, f"lie{count}.laz", count)
    assert p.stat().st_size < 20_000
    err, rss = _read_in_subprocess(p)
    _assert_one_line_input_error(err, f"lie{count}.laz")
    assert rss < GIB
    assert "LazrsError" not in err and "MemoryError" not in err
    with pytest.raises(InputError):
        list(__import__("toolkit.io.clouds", fromlist=["iter_cloud_chunks"]).iter_cloud_chunks(p, 100_000))


def test_honest_laz_still_reads(tmp_path):
    p = tmp_path / "ok.laz"
    xyz = np.random.default_rng(2).uniform(-5, 5, (2500, 3))
    write_cloud(p, xyz)
    c = read_cloud(p)
    assert len(c) == 2500 and np.abs(c.xyz - xyz).max() < 1e-4


def test_e57_record_count_is_checked_before_pye57_allocates(tmp_path, monkeypatch):
    # a lying recordCount cannot be written without redoing E57's per-page CRCs, so the header
    # pye57 reports is made to lie instead
    import pye57

    p = tmp_path / "s.e57"
    write_cloud(p, np.random.default_rng(3).uniform(0, 5, (200, 3)))
    monkeypatch.setattr(pye57.ScanHeader, "point_count", property(lambda self: 10**9))
    with pytest.raises(InputError, match=r"s.e57: E57 scan 0 of 1000000000 points .* needs 125000000 bytes"):
        read_cloud(p)
