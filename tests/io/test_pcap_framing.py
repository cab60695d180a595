"""Compiled classic-pcap framing (toolkit.io._framing) against a plain Python/struct reference reader.

The reference is the reader's former per-record loop: same blocks (``chunk_bytes`` reads, the short
tail carried over), same records, same header words and host times, same counters and messages.
"""

import logging
import struct

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io._framing import frame_records
from toolkit.io.pcap import PcapWriter, iter_udp_batches

_MAGIC_US, _MAGIC_NS = 0xA1B2C3D4, 0xA1B23C4D
_ARP = bytes(12) + b"\x08\x06" + bytes(28)  # an Ethernet frame that is not IPv4: counted as skipped


# ------------------------------------------------------------------------------------ reference
def _ref_read(path, chunk_bytes):
    """Blocks of (file_offset, host_time, src_port, dst_port, payload) as the former Python loop framed them."""
    with open(path, "rb") as fh:
        head = fh.read(24)
        endian = "<" if struct.unpack("<I", head[:4])[0] in (_MAGIC_US, _MAGIC_NS) else ">"
        magic = struct.unpack(endian + "I", head[:4])[0]
        scale = 1e-9 if magic == _MAGIC_NS else 1e-6
        rec = struct.Struct(endian + "IIII")
        blocks, stats, file_pos, tail = [], {"records": 0, "skipped_non_udp": 0}, 24, b""
        warnings = []
        while True:
            block = fh.read(chunk_bytes)
            data = tail + block
            if not data:
                break
            pos, out, framed = 0, [], 0
            while pos + 16 <= len(data):
                sec, frac, incl, _ = rec.unpack_from(data, pos)
                if incl > 262144:
                    raise InputError(f"{path}: byte offset {file_pos + pos}: corrupt pcap record length {incl}")
                if pos + 16 + incl > len(data):
                    break
                frame = data[pos + 16:pos + 16 + incl]
                stats["records"] += 1
                framed += 1
                if frame[12:14] == b"\x08\x00" and frame[23] == 17:
                    sp, dp, ulen = struct.unpack_from(">HHH", frame, 34)
                    out.append((file_pos + pos, sec + frac * scale, sp, dp, frame[42:42 + ulen - 8]))
                else:
                    stats["skipped_non_udp"] += 1
                pos += 16 + incl
            if not block and pos < len(data):
                warnings.append(f"byte offset {file_pos + pos}: truncated last record ({len(data) - pos} bytes)")
                stats["truncated_records"] = 1
                stats["truncated_bytes"] = len(data) - pos
                pos = len(data)
            if framed:  # a block with records gives a batch, even when none of them is UDP
                blocks.append(out)
            tail = data[pos:]
            file_pos += pos
            if not block:
                break
    return blocks, stats, warnings


def _got(path, chunk_bytes):
    stats = {}
    batches = list(iter_udp_batches(path, chunk_bytes=chunk_bytes, stats=stats))
    # compared only after every block was read: earlier batches' buffers must still hold their payloads
    blocks = [[(int(b.file_offset[i]), float(b.host_time[i]), int(b.src_port[i]), int(b.dst_port[i]), b.payload(i))
               for i in range(len(b))] for b in batches]
    return blocks, {k: v for k, v in stats.items() if v or k in ("records", "skipped_non_udp")}


# ------------------------------------------------------------------------------------ captures
def _write_capture(path, nanosecond, n=240, seed=0):
    """PcapWriter capture with mixed payload lengths (empty, small, typical, and records spanning many blocks)."""
    rng = np.random.default_rng(seed)
    lengths = rng.choice([0, 1, 24, 100, 1362, 1400, 9000, 30000], size=n, p=[.05, .05, .2, .1, .4, .1, .07, .03])
    t = 1.7e9 + np.cumsum(rng.uniform(0, 2e-3, n))
    with PcapWriter(path, nanosecond=nanosecond) as w:
        for i in range(0, n, 17):
            sl = slice(i, min(n, i + 17))
            w.write_batch(t[sl], 50000 + np.arange(sl.start, sl.stop) % 5, (56001, 10001, 2368)[i % 3],
                          [rng.bytes(int(k)) for k in lengths[sl]])
    return path


def _records_of(path):
    """(header fields, frame) of every record of a little-endian classic pcap."""
    data = path.read_bytes()
    head = struct.unpack_from("<IHHiIII", data, 0)
    out, pos = [], 24
    while pos < len(data):
        sec, frac, incl, orig = struct.unpack_from("<IIII", data, pos)
        out.append(((sec, frac, incl, orig), data[pos + 16:pos + 16 + incl]))
        pos += 16 + incl
    return head, out


def _repack(src, dst, endian, arp_every=0):
    """`src` rewritten by hand with struct in byte order `endian`; optionally a non-UDP frame every k records."""
    head, recs = _records_of(src)
    parts = [struct.pack(endian + "IHHiIII", *head)]
    for i, ((sec, frac, _, _), frame) in enumerate(recs):
        if arp_every and i % arp_every == 0:
            parts.append(struct.pack(endian + "IIII", sec, frac, len(_ARP), len(_ARP)) + _ARP)
        parts.append(struct.pack(endian + "IIII", sec, frac, len(frame), len(frame)) + frame)
    dst.write_bytes(b"".join(parts))
    return dst


def _offsets(path, endian):
    """Byte offsets of the record headers of a classic pcap."""
    data = path.read_bytes()
    out, pos = [], 24
    while pos + 16 <= len(data):
        out.append(pos)
        pos += 16 + struct.unpack_from(endian + "I", data, pos + 8)[0]
    return out


@pytest.fixture(params=[("<", False), ("<", True), (">", False), (">", True)], ids=["le-us", "le-ns", "be-us", "be-ns"])
def capture(request, tmp_path):
    endian, ns = request.param
    src = _write_capture(tmp_path / "w.pcap", ns)
    if endian == "<":
        return src, endian
    return _repack(src, tmp_path / "be.pcap", ">", arp_every=7), endian


# ------------------------------------------------------------------------------------ tests
@pytest.mark.parametrize("chunk", [100, 1000, 4097, 1 << 20])
def test_batches_match_reference(capture, chunk):
    path, _ = capture
    want, want_stats, _ = _ref_read(path, chunk)
    got, got_stats = _got(path, chunk)
    assert got_stats == want_stats
    assert len(got) == len(want)  # the same blocks
    for g, w in zip(got, want, strict=True):
        assert g == w  # offsets, bit-identical host times, ports, payload bytes


def test_writer_capture_with_non_udp_frames(tmp_path):
    src = _write_capture(tmp_path / "w.pcap", False, seed=3)
    p = _repack(src, tmp_path / "arp.pcap", "<", arp_every=5)
    want, want_stats, _ = _ref_read(p, 1000)
    got, got_stats = _got(p, 1000)
    assert got == want and got_stats == want_stats and want_stats["skipped_non_udp"] == 48


@pytest.mark.parametrize("cut", [5, 16 + 30, 900])  # inside a record header, a frame header, a payload
@pytest.mark.parametrize("chunk", [100, 4097, 1 << 20])
def test_truncated_last_record(capture, tmp_path, caplog, cut, chunk):
    path, endian = capture
    last = _offsets(path, endian)[-1]
    size = path.stat().st_size
    if size - last <= cut:
        pytest.skip("last record shorter than the cut")
    p = tmp_path / "trunc.pcap"
    p.write_bytes(path.read_bytes()[:last + cut])
    want, want_stats, want_warn = _ref_read(p, chunk)
    with caplog.at_level(logging.WARNING, logger="toolkit.io.pcap"):
        got, got_stats = _got(p, chunk)
    assert got == want
    assert got_stats == want_stats
    assert got_stats["truncated_records"] == 1 and got_stats["truncated_bytes"] == cut
    assert any(f"byte offset {last}: truncated last record ({cut} bytes) ignored" in r.getMessage()
               for r in caplog.records)
    assert want_warn == [f"byte offset {last}: truncated last record ({cut} bytes)"]


@pytest.mark.parametrize("which", [0, 1, 57, -1])
@pytest.mark.parametrize("chunk", [100, 4097, 1 << 20])
def test_corrupt_record_length_names_its_offset(capture, tmp_path, which, chunk):
    path, endian = capture
    off = _offsets(path, endian)[which]
    data = bytearray(path.read_bytes())
    struct.pack_into(endian + "I", data, off + 8, 262145)
    p = tmp_path / "bad.pcap"
    p.write_bytes(bytes(data))
    msg = f"byte offset {off}: corrupt pcap record length 262145"
    with pytest.raises(InputError, match=msg):
        _ref_read(p, chunk)
    with pytest.raises(InputError, match=msg):
        list(iter_udp_batches(p, chunk_bytes=chunk))


def test_record_of_max_length_is_not_corrupt(tmp_path):
    head = struct.pack(">IHHiIII", _MAGIC_US, 2, 4, 0, 0, 65535, 1)
    frame = _ARP + bytes(262144 - len(_ARP))
    p = tmp_path / "max.pcap"
    p.write_bytes(head + struct.pack(">IIII", 1, 2, len(frame), len(frame)) + frame)
    stats = {}
    assert [len(b) for b in iter_udp_batches(p, chunk_bytes=4097, stats=stats)] == [0]
    assert stats == {"records": 1, "skipped_non_udp": 1}


@pytest.mark.parametrize("big_endian", [False, True])
def test_kernel_outputs(big_endian):
    e = ">" if big_endian else "<"
    recs = [(7, 999999, b"abc"), (0xFFFFFFFF, 0x80000001, b""), (3, 4, bytes(10))]
    buf = b"".join(struct.pack(e + "IIII", s, f, len(d), len(d)) + d for s, f, d in recs)
    full = np.frombuffer(buf + struct.pack(e + "IIII", 1, 2, 50, 50) + bytes(10), np.uint8)
    st, sec, frac, incl, stop, err = frame_records(full, big_endian, 262144)
    assert st.dtype == sec.dtype == frac.dtype == incl.dtype == np.int64
    assert st.tolist() == [0, 19, 35] and stop == len(buf) and err == -1
    assert sec.tolist() == [7, 0xFFFFFFFF, 3] and frac.tolist() == [999999, 0x80000001, 4]
    assert incl.tolist() == [3, 0, 10]
    st, *_, stop, err = frame_records(full[:len(buf) + 15], big_endian, 262144)  # header incomplete
    assert st.size == 3 and stop == len(buf) and err == -1
    assert frame_records(full[:0], big_endian, 262144)[4:] == (0, -1)
    st, *_, stop, err = frame_records(full, big_endian, 9)  # incl_len 10 > 9 at offset 35
    assert st.size == 0 and err == 35
