"""Fuzzing the capture containers (issue 18): pcapng blocks, LVX frame chains, ROS1 bag chunk indexes.

Whatever the damage, a reader yields data or raises InputError (one line, naming the file), never
another exception, never a hang; and what it yields from an undamaged prefix is what the whole
file gives there.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.helpers.synth import make_capture, pcap_to_pcapng
from toolkit.errors import InputError
from toolkit.io.livox import encode_livox_packets
from toolkit.io.lvx import LvxDevice, iter_lvx, read_lvx_header, write_lvx
from toolkit.io.pcap import iter_udp_batches

_DEEP = int(os.environ.get("MIRRORLIDAR_FUZZ_EXAMPLES", "0"))
FUZZ = settings(max_examples=_DEEP or 80, deadline=None, derandomize=not _DEEP, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
WORK = Path()  # the module's scratch folder, set by _scratch (pytest's tmp_path_factory cleans it up)


@pytest.fixture(scope="module", autouse=True)
def _scratch(tmp_path_factory) -> None:
    """A scratch folder under pytest's temporary root (it was a mkdtemp at import that stayed in /tmp)."""
    global WORK
    WORK = tmp_path_factory.mktemp("capfuzz")


def _write(name: str, data: bytes) -> Path:
    p = WORK / name
    p.write_bytes(data)
    return p


def _payloads(path: Path, chunk: int = 1 << 12) -> list[bytes]:
    return [b.payload(i) for b in iter_udp_batches(path, chunk_bytes=chunk) for i in range(len(b))]


# ----------------------------------------------------------------------------- pcapng
@pytest.fixture(scope="module")
def pcapng_bytes() -> bytes:
    make_capture(WORK / "small.pcap", seconds=0.06, seed=61)
    pcap_to_pcapng(WORK / "small.pcap", WORK / "small.pcapng", sections=2)
    return (WORK / "small.pcapng").read_bytes()


def _block_starts(data: bytes) -> list[int]:
    """Offsets of the blocks (both byte orders), parsed independently."""
    out, p, e = [], 0, "<"
    while p + 12 <= len(data):
        t = struct.unpack_from("<I", data, p)[0]
        if t == 0x0A0D0D0A:
            e = "<" if data[p + 8:p + 12] == b"\x4d\x3c\x2b\x1a" else ">"
        out.append(p)
        p += struct.unpack_from(e + "I", data, p + 4)[0]
    return out


@pytest.mark.slow
@FUZZ
@given(st.floats(0, 1), st.sampled_from([1 << 10, 1 << 14, 1 << 20]))
def test_pcapng_truncated_anywhere_gives_a_prefix(pcapng_bytes, frac, chunk):
    full = _payloads(_write("full.pcapng", pcapng_bytes))
    cut = _write("cut.pcapng", pcapng_bytes[: int(len(pcapng_bytes) * frac)])
    try:
        got = _payloads(cut, chunk)
    except InputError as exc:  # too short for a section header
        assert "cut.pcapng" in str(exc) and "\n" not in str(exc)
        return
    assert got == full[: len(got)]


@pytest.mark.slow
@FUZZ
@given(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 11), st.integers(0, 255)), min_size=1, max_size=6),
       st.sampled_from([1 << 10, 1 << 20]))
def test_pcapng_damaged_block_headers(pcapng_bytes, edits, chunk):
    starts = _block_starts(pcapng_bytes)
    b = bytearray(pcapng_bytes)
    for which, field, val in edits:  # type, length and the first body words of some block
        b[starts[which % len(starts)] + field] = val
    p = _write("bad.pcapng", bytes(b))
    try:
        got = _payloads(p, chunk)
    except InputError as exc:
        assert "bad.pcapng" in str(exc) and "\n" not in str(exc)
        return
    assert all(len(x) <= 65535 for x in got)


@FUZZ
@given(st.integers(12, 1 << 31).map(lambda n: n // 4 * 4), st.integers(0, 3))
def test_pcapng_any_block_length(pcapng_bytes, length, which):
    starts = [s for s in _block_starts(pcapng_bytes) if struct.unpack_from("<I", pcapng_bytes, s)[0] == 6]
    b = bytearray(pcapng_bytes)
    s = starts[which * 7 % len(starts)]
    b[s + 4:s + 8] = struct.pack("<I", length)
    try:
        _payloads(_write("len.pcapng", bytes(b)))
    except InputError as exc:
        assert f"byte offset {s}" in str(exc)


# ----------------------------------------------------------------------------- LVX frame chains
@pytest.fixture(scope="module")
def lvx_file() -> tuple[bytes, int, int]:
    n = 60
    stamps = np.arange(n, dtype=np.int64) * 1_000_000
    rows = encode_livox_packets(stamps, np.full((n, 100, 3), 2.0), 7, 0, 4)
    p = WORK / "chain.lvx"
    write_lvx(p, rows, 10.0 + np.arange(n) * 0.004, devices=[LvxDevice("SN00000000000001")])
    return p.read_bytes(), read_lvx_header(p).data_offset, n


def _frames(data: bytes, pos: int) -> list[int]:
    out = []
    while pos + 24 <= len(data):
        out.append(pos)
        pos = struct.unpack_from("<Q", data, pos + 8)[0]
    return out


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 100), st.sampled_from([0, 8, 16]), st.integers(0, 2**64 - 1)),
                min_size=1, max_size=4))
def test_lvx_any_frame_chain_terminates(lvx_file, edits):
    data, first, n = lvx_file
    frames = _frames(data, first)
    b = bytearray(data)
    for which, field, val in edits:  # current, next or index of some frame, any value
        struct.pack_into("<Q", b, frames[which % len(frames)] + field, val)
    p = _write("chain_bad.lvx", bytes(b))
    try:
        got = sum(len(batch) for batch in iter_lvx(p, chunk_frames=3))
    except InputError as exc:
        assert "chain_bad.lvx" in str(exc) and "byte offset" in str(exc)
        return
    assert got <= n  # the chain only moves forward: no packet is read twice


# ----------------------------------------------------------------------------- ROS1 bag indexes
@pytest.fixture(scope="module")
def bag_bytes() -> bytes:
    from toolkit.io.rosbag import BagWriter

    p = WORK / "small.bag"
    rng = np.random.default_rng(3)
    with BagWriter(p) as w:
        for m in range(6):
            w.write_livox_custom("/livox/lidar", [(100 + m) * 10**8], [m * 10**8], [50], np.arange(50) * 1000,
                                 rng.uniform(1, 5, (50, 3)), np.full(50, 9))
    return p.read_bytes()


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 4000), st.integers(0, 255)), min_size=1, max_size=6), st.floats(0.3, 1.0))
def test_bag_damaged_index_or_tail(bag_bytes, edits, keep):
    from toolkit.io.rosbag import iter_livox_custom

    b = bytearray(bag_bytes[: max(20, int(len(bag_bytes) * keep))])
    for back, val in edits:  # the connection and chunk-info records sit at the end of a ROS1 bag
        b[-1 - back % len(b)] = val
    p = _write("bad.bag", bytes(b))
    try:
        msgs = list(iter_livox_custom(p))
    except InputError as exc:
        assert "bad.bag" in str(exc) and "\n" not in str(exc)
        return
    assert all(m.xyz.shape[1] == 3 for m in msgs)
