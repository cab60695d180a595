"""Livox SDK v1 packet encoder/decoder round trips against independent byte-level parsing."""

import struct

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.livox import (
    PACKET_LENGTH,
    POINTS_PER_PACKET,
    decode_livox_packets,
    encode_livox_packets,
    point_interval_ns,
)


def _cloud(rng, shape):
    d = rng.uniform(1.0, 200.0, shape)
    az = rng.uniform(-0.33, 0.33, shape)
    el = rng.uniform(-0.33, 0.33, shape)
    return np.stack([d * np.cos(el) * np.cos(az), d * np.cos(el) * np.sin(az), d * np.sin(el)], axis=-1)


def test_packet_lengths_match_sdk():
    assert PACKET_LENGTH == {0: 1318, 1: 918, 2: 1362, 3: 978, 4: 1362, 5: 786}


def test_cartesian_type0_bytes_and_round_trip():
    rng = np.random.default_rng(0)
    p = 50
    pts = _cloud(rng, (p, 100))
    refl = rng.integers(0, 256, (p, 100))
    stamps = rng.integers(0, 10**9, p).astype(np.uint64)
    pk = encode_livox_packets(stamps, pts, refl, data_type=0, timestamp_type=4, slot=2, lidar_id=3)
    assert pk.shape == (p, 1318)
    # independent parse of packet 7 with struct
    b = pk[7].tobytes()
    ver, slot, lid, _, err, tst, dt, ts = struct.unpack_from("<BBBBIBBQ", b, 0)
    assert (ver, slot, lid, err, tst, dt, ts) == (5, 2, 3, 0, 4, 0, int(stamps[7]))
    x, y, z, r = struct.unpack_from("<iiiB", b, 18 + 13 * 42)
    assert (x, y, z) == tuple(np.rint(pts[7, 42] * 1000).astype(int)) and r == refl[7, 42]
    dec = decode_livox_packets(pk)
    assert dec.data_type == 0 and len(dec) == p
    np.testing.assert_array_equal(dec.stamp_ns(), stamps.astype(np.int64))
    np.testing.assert_allclose(dec.points_xyz(), pts, atol=0.5e-3 + 1e-12)
    np.testing.assert_array_equal(dec.reflectivity(), refl)
    np.testing.assert_array_equal(dec.slot, 2)
    np.testing.assert_allclose(dec.point_offsets_ns()[:3], [0, 10_000, 20_000])


@pytest.mark.parametrize("data_type", [1, 3])
def test_spherical_round_trip(data_type):
    rng = np.random.default_rng(data_type)
    n = POINTS_PER_PACKET[data_type]
    pts = _cloud(rng, (20, n))
    pk = encode_livox_packets(np.arange(20) * 1000, pts, 7, data_type=data_type, tags=3)
    dec = decode_livox_packets(pk)
    xyz = dec.points_xyz()
    # depth 1 mm, angles 0.01 deg: error <= 0.5 mm + r * 0.005 deg * sqrt(2)
    r = np.linalg.norm(pts, axis=-1)
    err = np.linalg.norm(xyz - pts, axis=-1)
    assert np.all(err <= 0.5e-3 + r * np.radians(0.005) * 1.5)
    # independent decode of one point
    b = pk[3].tobytes()
    depth, zen, azi = struct.unpack_from("<IHH", b, 18 + dec.points.dtype.itemsize * 5)
    z = depth * 1e-3 * np.cos(np.radians(zen / 100))
    assert abs(z - xyz[3, 5, 2]) < 1e-9
    if data_type == 3:
        np.testing.assert_array_equal(dec.tags(), 3)


def test_spherical_input_coords():
    pk = encode_livox_packets([5], np.tile([[10.0, np.pi / 2, 0.1]], (1, 100, 1)), 1, data_type=1, coords="spherical")
    xyz = decode_livox_packets(pk).points_xyz()[0, 0]
    np.testing.assert_allclose(xyz, [10 * np.cos(0.1), 10 * np.sin(0.1), 0.0], atol=1e-3)


@pytest.mark.parametrize("data_type", [4, 5])
def test_dual_return_types(data_type):
    rng = np.random.default_rng(9)
    first = _cloud(rng, (4, 48))
    second = first * 1.3  # same direction, longer range (needed for type 5)
    pts = np.stack([first, second], axis=2)
    refl = np.stack([np.full((4, 48), 10), np.full((4, 48), 20)], axis=2)
    dec = decode_livox_packets(encode_livox_packets(np.arange(4), pts, refl, data_type=data_type))
    xyz = dec.points_xyz()
    assert xyz.shape == (4, 96, 3)
    r = np.linalg.norm(pts, axis=-1).reshape(4, 96)
    assert np.all(np.linalg.norm(xyz - pts.reshape(4, 96, 3), axis=-1) <= 0.5e-3 + r * np.radians(0.01))
    np.testing.assert_array_equal(dec.reflectivity()[0, :4], [10, 20, 10, 20])
    off = dec.point_offsets_ns()
    assert off[0] == off[1] and abs(off[2] - point_interval_ns(data_type)) < 1e-9


def test_timestamp_types_0_1_3():
    pts = np.zeros((3, 100, 3))
    raw = np.array([0, 123456789012, 2**63], dtype=np.uint64)
    for tt in (0, 1):
        dec = decode_livox_packets(encode_livox_packets(raw[:2], pts[:2], 0, timestamp_type=tt))
        np.testing.assert_array_equal(dec.stamp_ns(), raw[:2].astype(np.int64))
        np.testing.assert_array_equal(dec.timestamp_type, tt)
    utc = np.array(["2023-03-05T14:25:36.123456", "2000-01-01T00:00:00", "2024-02-29T23:59:59.999999"],
                   dtype="datetime64[ns]").astype(np.int64)
    pk = encode_livox_packets(utc, pts, 0, timestamp_type=3)
    b = pk[0].tobytes()
    assert tuple(b[10:14]) == (23, 3, 5, 14)
    assert struct.unpack_from("<I", b, 14)[0] == (25 * 60 + 36) * 1_000_000 + 123456
    np.testing.assert_array_equal(decode_livox_packets(pk).stamp_ns(), utc)


def test_decode_errors_name_offset():
    pk = encode_livox_packets([1], np.zeros((1, 100, 3)), 0)
    bad = pk.copy()
    bad[0, 8] = 2
    with pytest.raises(InputError, match="offset 8"):
        decode_livox_packets(bad)
    with pytest.raises(InputError, match="offset 9"):
        decode_livox_packets(pk[:, :918])
