"""Scans from bags: PointCloud2 (one message a scan, per-point time) and Livox CustomMsg
(messages joined per scan period), the same (points, t, intensity) sequence as a scan folder."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.errors import InputError
from toolkit.io.bag_clouds import BagScans
from toolkit.io.rosbag import BagWriter


@pytest.mark.parametrize("suffix", [".bag", ""])  # ROS1 file, ROS2 folder
def test_pointcloud2_scans(tmp_path, suffix):
    rng = np.random.default_rng(0)
    path = tmp_path / f"clouds{suffix}"
    scans = [rng.normal(size=(100 + k, 3)) * 5 for k in range(4)]
    with BagWriter(path, ros=1 if suffix else 2) as w:
        for k, s in enumerate(scans):
            t0 = 10.0 + 0.1 * k
            w.write_pointcloud2("/points", int(t0 * 1e9), s, np.arange(len(s)), t0 + np.linspace(0, 0.09, len(s)))
    b = BagScans(path)
    assert len(b) == 4 and b.kind == "pointcloud2"
    np.testing.assert_allclose(b.times, 10.0 + 0.1 * np.arange(4) + 0.09, atol=1e-6)  # last point time
    for k in (0, 3, 1):  # out of order too
        xyz, t, inten = b.read(k)
        np.testing.assert_allclose(xyz, scans[k], atol=1e-5)
        np.testing.assert_array_equal(inten, np.arange(len(scans[k])))
    assert [len(p) for p, _ in b] == [100, 101, 102, 103]


def test_livox_custom_joined_per_period(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / "livox.bag"
    m, per = 10, 50  # ten 0.1 s messages
    xyz = rng.uniform(1, 20, (m * per, 3))
    offs = np.tile(np.linspace(0, 0.099e9, per).astype(np.int64), m)
    base = (5e9 + np.arange(m) * 1e8).astype(np.int64)
    with BagWriter(path, ros=1) as w:
        w.write_livox_custom("/livox/lidar", base, base, np.full(m, per), offs, xyz, np.arange(m * per) % 255)
    b = BagScans(path, scan_period_s=0.3)
    assert b.kind == "custom"
    sizes = [len(p) for p, _ in b]
    assert sum(sizes) <= m * per and all(s >= 3 * per for s in sizes)
    assert np.all(np.diff(b.times) > 0.25)
    # a scan closes with the message that reaches 0.3 s after its first point (four 0.1 s
    # messages here), timed at its last point; the last two messages do not fill a scan
    assert sizes == [4 * per, 4 * per]
    np.testing.assert_allclose(b.times, [5.399, 5.799], atol=1e-6)
    got, t, inten = b.read(1)
    np.testing.assert_allclose(got, xyz[4 * per:8 * per], atol=1e-5)
    np.testing.assert_array_equal(inten, np.arange(4 * per, 8 * per) % 255)
    assert t == b.times[1]
    with pytest.raises(InputError, match="scan-period"):
        BagScans(path, scan_period_s=-1)
