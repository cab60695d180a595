"""VLP-16 packets: writer round trip through velodyne-decoder, model detection, the real capture."""

import logging

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.pcap import write_pcap_arrays
from toolkit.io.velodyne import decode_packets, detect_model, encode_vlp16_packets, iter_velodyne_pcap

VLP16_ELEVATION = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], float)


def _vlp16_packets(p=30, product=0x22, rpm=600.0, seed=0):
    rng = np.random.default_rng(seed)
    block_us = 110.592
    step = rpm * 360 / 60e6 * block_us
    az = (37.0 + np.arange(p * 12) * step).reshape(p, 12) % 360
    dist = rng.uniform(2.0, 60.0, (p, 12, 16))
    dist = np.concatenate([dist, dist + rng.normal(0, 0.004, dist.shape)], axis=2)  # second firing, ~same range
    ts = 2_000_000 + np.rint(np.arange(p) * 12 * block_us).astype(np.int64)
    return encode_vlp16_packets(az, dist, 77, ts, product=product), az, dist, ts


def test_writer_layout():
    pk, az, dist, ts = _vlp16_packets(3)
    assert pk.shape == (3, 1206)
    assert pk[0, 0] == 0xFF and pk[0, 1] == 0xEE and pk[0, 100] == 0xFF
    assert int.from_bytes(pk[1, 102:104].tobytes(), "little") == round(az[1, 1] * 100) % 36000
    assert int.from_bytes(pk[0, 4:6].tobytes(), "little") == round(dist[0, 0, 0] / 0.002)
    assert int.from_bytes(pk[2, 1200:1204].tobytes(), "little") == ts[2]
    assert pk[0, 1204] == 0x37 and pk[0, 1205] == 0x22


def test_decode_round_trip_geometry():
    pk, az, dist, ts = _vlp16_packets()
    det = detect_model(pk)
    assert det.model == "VLP-16" and abs(det.block_duration_us - 110.592) < 2
    v = decode_packets(pk, 1e9 + ts * 1e-6)
    n_valid = int(np.sum(dist > 0.4))
    assert len(v) == n_valid
    r = np.sqrt(v.x**2 + v.y**2 + v.z**2)
    assert set(np.unique(v.ring)) == set(range(16))
    # each decoded range must be one of the encoded ranges (within 2 mm quantisation + 11.2 mm laser offsets)
    enc = np.sort(np.rint(dist.ravel() / 0.002) * 0.002)
    idx = np.clip(np.searchsorted(enc, r), 1, enc.size - 1)
    near = np.minimum(np.abs(enc[idx] - r), np.abs(enc[idx - 1] - r))
    assert near.max() < 0.015
    el = np.degrees(np.arcsin(v.z / r))
    for ring in range(16):
        want = np.sort(VLP16_ELEVATION)[ring]
        assert abs(np.median(el[v.ring == ring]) - want) < 0.3


def test_product_byte_contradiction_is_detected_and_logged(caplog):
    pk, _, dist, ts = _vlp16_packets(product=0x21)  # as in the real capture
    with caplog.at_level(logging.WARNING):
        v = decode_packets(pk, 1e9 + ts * 1e-6)
    assert "contradicts" in caplog.text
    assert set(np.unique(v.ring)) == set(range(16))


def test_hdl32_timing_and_undecidable_data():
    p = 20
    az = (np.arange(p * 12) * 0.1659).reshape(p, 12)  # 600 rpm, 46.08 us per block
    rng = np.random.default_rng(3)
    dist = rng.uniform(2, 50, (p, 12, 32))
    ts = np.rint(np.arange(p) * 12 * 46.08).astype(np.int64)
    assert detect_model(encode_vlp16_packets(az, dist, 5, ts, product=0x21)).model == "HDL-32E"
    # VLP-16 timing but 32 unrelated channels: neither model fits -> refuse without a model
    az16 = (np.arange(p * 12) * 0.398).reshape(p, 12)
    bad = encode_vlp16_packets(az16, dist, 5, np.rint(np.arange(p) * 1327.1).astype(np.int64), product=0x21)
    assert detect_model(bad).model is None
    with pytest.raises(InputError, match="give the model"):
        decode_packets(bad, np.arange(p) * 0.0013)
    v = decode_packets(bad, np.arange(p) * 0.0013, model="vlp16")
    assert set(np.unique(v.ring)) == set(range(16))


def test_pcap_stream(tmp_path):
    pk, _, dist, ts = _vlp16_packets(p=100)
    path = tmp_path / "v.pcap"
    write_pcap_arrays(path, 1e9 + ts * 1e-6, 2368, 2368, pk)
    chunks = list(iter_velodyne_pcap(path, chunk_packets=40))
    assert [len(c) > 0 for c in chunks] == [True, True, True]
    assert sum(len(c) for c in chunks) == int(np.sum(dist > 0.4))
    t = np.concatenate([c.t for c in chunks])
    assert np.all(np.diff(t) > -1e-4)


def test_real_vlp16_capture_decodes_as_16_rings(realdata, caplog):
    path = realdata / "velodyne-vlp16" / "velodyne_vlp16.pcap"
    with caplog.at_level(logging.WARNING):
        chunks = list(iter_velodyne_pcap(path, chunk_packets=1000))
    assert "0x21" in caplog.text
    x = np.concatenate([c.x for c in chunks])
    y = np.concatenate([c.y for c in chunks])
    z = np.concatenate([c.z for c in chunks])
    ring = np.concatenate([c.ring for c in chunks])
    assert set(np.unique(ring)) == set(range(16))
    el = np.degrees(np.arctan2(z, np.hypot(x, y)))
    med = np.array([np.median(el[ring == k]) for k in range(16)])
    np.testing.assert_allclose(med, np.arange(-15, 16, 2), atol=0.3)
    assert np.hypot(x, y).max() < 130
