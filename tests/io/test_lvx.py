"""LVX v1.1 / v1.0 writer and reader: byte layout checked with struct, packets round trip."""

import struct

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.livox import decode_livox_packets, encode_livox_packets
from toolkit.io.lvx import LvxDevice, iter_lvx, read_lvx_header, write_lvx


def _packets(p=300, data_type=0, seed=0):
    rng = np.random.default_rng(seed)
    n = 100 if data_type in (0, 1) else 96
    pts = rng.uniform(-50, 50, (p, n, 3))
    pts[..., 0] = np.abs(pts[..., 0]) + 1
    stamps = (np.arange(p) * 1_000_000) % 1_000_000_000
    return encode_livox_packets(stamps, pts, rng.integers(0, 255, (p, n)), data_type=data_type), pts


@pytest.mark.parametrize("version", ["1.1", "1.0"])
def test_round_trip(tmp_path, version):
    pk, pts = _packets()
    host = 10.0 + np.arange(pk.shape[0]) * 1e-3
    path = tmp_path / "a.lvx"
    dev = LvxDevice(lidar_sn="1PQDH5B00100041", index=0, device_type=1, extrinsic=(1.0, 2.0, 3.0, 0.1, 0.2, 0.3))
    write_lvx(path, pk, host, frame_duration_ms=50, devices=[dev], version=version)
    raw = path.read_bytes()
    assert raw[:10] == b"livox_tech" and raw[17] == (0 if version == "1.0" else 1)
    assert struct.unpack_from("<I", raw, 20)[0] == 0xAC0EA767
    hdr = read_lvx_header(path)
    assert hdr.devices[0].lidar_sn == "1PQDH5B00100041"
    np.testing.assert_allclose(hdr.devices[0].extrinsic, dev.extrinsic, rtol=1e-6)
    # first frame header: current offset == data offset, frames of 50 ms -> 50 packets
    cur, nxt, idx = struct.unpack_from("<QQQ", raw, hdr.data_offset)
    assert cur == hdr.data_offset and idx == 0
    hsize = 32 if version == "1.0" else 24
    assert nxt - cur == hsize + 50 * 1319
    batches = list(iter_lvx(path, chunk_frames=2))
    assert sum(len(b) for b in batches) == pk.shape[0]
    rows = np.concatenate([b.rows(1318)[1] for b in batches])
    np.testing.assert_array_equal(rows, pk)
    ht = np.concatenate([b.host_time for b in batches])
    fr = np.floor(host * 1000 / 50)
    np.testing.assert_allclose(ht, (fr - fr[0]) * 0.05, atol=1e-9)
    dec = decode_livox_packets(rows)
    np.testing.assert_allclose(dec.points_xyz(), pts, atol=5e-4 + 1e-12)
    fo = np.concatenate([b.file_offset for b in batches])
    assert raw[fo[5] + 9] == 0 and raw[fo[5] - 1] == 0 and raw[fo[5]] == 5  # data_type, device, version


def test_gaps_keep_frame_time(tmp_path):
    pk, _ = _packets(4)
    path = tmp_path / "g.lvx"
    write_lvx(path, pk, [1.00, 1.01, 1.31, 2.02])
    ht = np.concatenate([b.host_time for b in iter_lvx(path)])
    np.testing.assert_allclose(ht, [0.0, 0.0, 0.3, 1.0], atol=1e-9)


def test_mixed_types_and_imu_skipped(tmp_path):
    a, _ = _packets(10, data_type=2)
    b, _ = _packets(10, data_type=1)
    imu = np.zeros(42, np.uint8)
    imu[0], imu[9] = 5, 6
    payloads = [bytes(r) for r in a] + [bytes(imu)] + [bytes(r) for r in b]
    path = tmp_path / "m.lvx"
    write_lvx(path, payloads, np.arange(21) * 0.01)
    batches = list(iter_lvx(path))
    n2 = sum(int((bb.payload_length == 1362).sum()) for bb in batches)
    n1 = sum(int((bb.payload_length == 918).sum()) for bb in batches)
    assert (n2, n1) == (10, 10)


def test_bad_files(tmp_path):
    p = tmp_path / "x.lvx"
    p.write_bytes(b"not an lvx at all" * 4)
    with pytest.raises(InputError, match="byte offset 0"):
        list(iter_lvx(p))
    pk, _ = _packets(100)
    good = tmp_path / "g.lvx"
    write_lvx(good, pk, np.arange(100) * 1e-3)
    raw = bytearray(good.read_bytes())
    off = read_lvx_header(good).data_offset
    raw[off:off + 8] = struct.pack("<Q", 12345)
    bad = tmp_path / "b.lvx"
    bad.write_bytes(bytes(raw))
    with pytest.raises(InputError, match=f"byte offset {off}"):
        list(iter_lvx(bad))
