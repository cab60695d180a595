"""Encoder packet round trips (DESIGN.md §4)."""

import numpy as np
import pytest

from toolkit.constants import COUNTS_PER_REV
from toolkit.errors import InputError
from toolkit.io.encoder import (
    ENCODER_DTYPE,
    FLAG_HOMED,
    FLAG_PPS,
    decode_encoder_packets,
    encode_encoder_packets,
    read_encoder_log,
    write_encoder_log,
)


def test_layout_is_24_bytes_little_endian():
    assert ENCODER_DTYPE.itemsize == 24
    pk = encode_encoder_packets([0x01020304], [0x1122334455667788], [15199], [FLAG_HOMED | FLAG_PPS])
    assert pk.shape == (1, 24)
    b = pk[0].tobytes()
    assert b[:4] == b"ENC1"
    assert b[4:8] == bytes([4, 3, 2, 1])
    assert b[8:16] == bytes([0x88, 0x77, 0x66, 0x55, 0x44, 0x33, 0x22, 0x11])
    assert int.from_bytes(b[16:20], "little") == 15199
    assert b[20] == 5 and b[21:] == b"\0\0\0"


def test_round_trip_and_seq_wrap(tmp_path):
    rng = np.random.default_rng(1)
    n = 5000
    seq = np.arange(n, dtype=np.int64) + (1 << 32) - 100  # wraps inside
    t = np.arange(n, dtype=np.uint64) * 1000 + 123
    c = rng.integers(0, COUNTS_PER_REV, n)
    f = rng.integers(0, 8, n)
    pk = encode_encoder_packets(seq, t, c, f)
    s = decode_encoder_packets(pk)
    np.testing.assert_array_equal(s.seq, (seq % (1 << 32)).astype(np.uint32))
    assert s.seq[99] == (1 << 32) - 1 and s.seq[100] == 0
    np.testing.assert_array_equal(s.time_us, t)
    np.testing.assert_array_equal(s.count, c)
    np.testing.assert_array_equal(s.flags, f)
    s2 = decode_encoder_packets(pk.tobytes())
    np.testing.assert_array_equal(s2.count, c)
    s3 = decode_encoder_packets([bytes(r) for r in pk[:10]])
    np.testing.assert_array_equal(s3.time_us, t[:10])
    write_encoder_log(tmp_path / "e.enc", pk)
    s4 = read_encoder_log(tmp_path / "e.enc")
    np.testing.assert_array_equal(s4.count, c)


def test_bad_magic_rows_dropped_and_counted():
    pk = encode_encoder_packets(np.arange(10), np.arange(10) * 1000, np.arange(10), 1)
    pk[3, 0] = ord("X")
    s = decode_encoder_packets(pk, host_time=np.arange(10.0))
    assert len(s) == 9 and s.n_malformed == 1
    assert 3 not in s.seq.tolist()
    np.testing.assert_array_equal(s.host_time, np.delete(np.arange(10.0), 3))


def test_truncated_log_names_offset(tmp_path):
    p = tmp_path / "bad.enc"
    p.write_bytes(encode_encoder_packets([1, 2], [0, 1000], [0, 1], 1).tobytes() + b"ENC1")
    with pytest.raises(InputError, match="byte offset 48"):
        read_encoder_log(p)
