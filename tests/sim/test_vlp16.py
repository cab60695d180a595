"""Simulated VLP-16 packets decode with velodyne-decoder into the simulated geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from toolkit.geometry.tait_bryan import pose_from_tait_bryan
from toolkit.io.velodyne import PACKET_SIZE, detect_model, iter_velodyne_pcap
from toolkit.sim import vlp16
from toolkit.sim.scenes import build_scene


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    scene = build_scene("npp")
    T = pose_from_tait_bryan([10.0, 10.0, 1.3, 0.0, 0.0, 0.3])
    scan = vlp16.scan_vlp16(scene, 0.0, 0.25, lambda t: T, cfg=vlp16.Vlp16Config(range_sigma_m=0.0))
    path = tmp_path_factory.mktemp("vlp") / "vlp16.pcap"
    vlp16.write_vlp16_pcap(path, scan)
    return scan, path, T


def test_packet_format_and_timing(sim):
    scan, path, _ = sim
    pk = vlp16.vlp16_packets(scan)
    assert pk.shape[1] == PACKET_SIZE == 1206
    assert np.all(pk[:, 1204] == 0x37) and np.all(pk[:, 1205] == 0x22)
    blocks = pk[:, :1200].reshape(-1, 12, 100)
    assert np.all(blocks[:, :, 0] == 0xFF) and np.all(blocks[:, :, 1] == 0xEE)
    # 754 packets/s: one packet per 12 × 2 × 55.296 µs
    ts = pk[:, 1200:1204].copy().view("<u4").ravel().astype(np.int64)
    np.testing.assert_allclose(np.diff(ts), 1327.104, atol=1.0)
    # laser k fires 2.304 µs after laser k-1; the second sequence 55.296 µs after the first
    np.testing.assert_allclose(np.diff(scan.t[0, 0, :16]) * 1e6, 2.304, atol=1e-6)
    assert (scan.t[0, 0, 16] - scan.t[0, 0, 0]) * 1e6 == pytest.approx(55.296)
    # block azimuth advances by 600 RPM × 110.592 µs = 0.398°
    step = np.diff(scan.azimuth_deg.ravel()) % 360.0
    np.testing.assert_allclose(step, 0.398, atol=0.001)
    assert detect_model(pk).model == "VLP-16"


def test_decoded_points_match_simulated_geometry(sim):
    scan, path, _ = sim
    pts = list(iter_velodyne_pcap(path))
    dec = np.concatenate([np.column_stack([p.x, p.y, p.z]) for p in pts])
    S = scan.sensor.reshape(-1, 3)
    S = S[np.isfinite(S[:, 0])]
    assert len(dec) == len(S)
    # velodyne-decoder uses x forward (manual's y), y left (manual's −x)
    ros = np.column_stack([S[:, 1], -S[:, 0], S[:, 2]])
    d, _ = cKDTree(ros).query(dec)
    r = np.linalg.norm(dec, axis=1)
    # 2 mm range steps, 0.01° azimuth steps and the decoder's azimuth interpolation
    assert np.percentile(d - 0.002 - r * np.radians(0.006), 99) < 0
    rings = np.concatenate([p.ring for p in pts])
    laser = np.argsort(vlp16.ELEVATIONS_DEG)[rings]  # ring 0 = lowest laser
    z0 = vlp16.VERTICAL_OFFSET_MM[laser] * 1e-3  # each beam starts this far above the centre
    elev = np.degrees(np.arctan2(dec[:, 2] - z0, np.hypot(dec[:, 0], dec[:, 1])))
    for r in range(16):
        np.testing.assert_allclose(elev[rings == r], -15 + 2 * r, atol=0.02)


def test_world_points_lie_on_surfaces(sim):
    scan, _, T = sim
    W = scan.world.reshape(-1, 3)
    S = scan.sensor.reshape(-1, 3)
    ok = np.isfinite(W[:, 0])
    np.testing.assert_allclose(S[ok] @ T[:3, :3].T + T[:3, 3], W[ok], atol=1e-9)
    assert ok.mean() > 0.5


def test_consecutive_windows_partition_the_packets():
    scene = build_scene("npp")
    T = pose_from_tait_bryan([10.0, 10.0, 1.3, 0.0, 0.0, 0.0])
    cfg = vlp16.Vlp16Config(range_sigma_m=0.0)
    whole = vlp16.scan_vlp16(scene, 0.0, 0.03, lambda t: T, cfg=cfg)
    parts = [vlp16.scan_vlp16(scene, a, b, lambda t: T, cfg=cfg) for a, b in ((0.0, 0.011), (0.011, 0.03))]
    np.testing.assert_array_equal(np.concatenate([p.timestamp_us for p in parts]), whole.timestamp_us)
    np.testing.assert_array_equal(np.concatenate([p.t for p in parts]), whole.t)
    np.testing.assert_array_equal(np.concatenate([p.distance for p in parts]), whole.distance)
