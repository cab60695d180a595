"""Velodyne VLP-16 simulation: the paper's reference lidar on the same robot (§5, Fig. 8).

16 lasers at −15°…+15° (2° apart, interleaved firing order), a firing sequence every
55.296 µs with 2.304 µs between lasers, two sequences per data block, 12 blocks per 1206-byte
packet (754 packets/s), the head spinning at 600 RPM by default. The block azimuth is the head
angle at the block's first firing; the packet timestamp is µs since the top of the UTC hour of
its first firing. Sensor frame as in the VLP-16 manual: x = R cosω sinα, y = R cosω cosα,
z = R sinω + offset (α azimuth clockwise from +y; each laser's beam origin sits the manual's
vertical offset above or below the centre). Range noise σ = 1.5 cm (±3 cm accuracy), 2 mm
resolution, 100 m maximum at good reflectivity. Packet encoding is `toolkit.io.velodyne`.
"""

from __future__ import annotations

import dataclasses
import logging
import os
from collections.abc import Callable

import numpy as np

from toolkit.sim.scenes import Scene

log = logging.getLogger(__name__)

ELEVATIONS_DEG = np.array([-15, 1, -13, 3, -11, 5, -9, 7, -7, 9, -5, 11, -3, 13, -1, 15], dtype=np.float64)
#: vertical offset of each laser's beam origin (VLP-16 manual, mm), applied by every decoder
VERTICAL_OFFSET_MM = np.array([11.2, -0.7, 9.7, -2.2, 8.1, -3.7, 6.6, -5.1, 5.1, -6.6, 3.7, -8.1, 2.2, -9.7, 0.7, -11.2])
SEQUENCE_US = 55.296
LASER_US = 2.304
BLOCK_US = 2 * SEQUENCE_US
PACKET_US = 12 * BLOCK_US
DATA_PORT = 2368


@dataclasses.dataclass
class Vlp16Config:
    """Sensor settings and error model."""

    rpm: float = 600.0
    azimuth0_deg: float = 0.0
    range_sigma_m: float = 0.015
    max_range_m: float = 100.0  # at ≥ 30 % reflectivity; scales with sqrt(reflectivity) below
    min_range_m: float = 0.5
    utc_offset_s: float = 1_765_000_017.25  # UTC (s) at controller time 0
    latency_s: float = 0.0004
    jitter_s: float = 0.0001


@dataclasses.dataclass
class Vlp16Scan:
    """Per firing (P packets × 12 blocks × 32 channels) arrays plus packet header data."""

    t: np.ndarray  # (P,12,32) controller time of each firing
    azimuth_deg: np.ndarray  # (P,12) block azimuths
    distance: np.ndarray  # (P,12,32) measured distance (0 = no return)
    reflectivity: np.ndarray  # (P,12,32) u8
    world: np.ndarray  # (P,12,32,3) true world points (NaN = no return)
    sensor: np.ndarray  # (P,12,32,3) true points in the sensor frame
    timestamp_us: np.ndarray  # (P,) µs since the top of the hour
    cfg: Vlp16Config


def firing_directions(azimuth_deg: np.ndarray, laser: np.ndarray) -> np.ndarray:
    """Unit directions in the VLP-16 frame for head azimuths and laser indices."""
    a = np.radians(azimuth_deg)
    w = np.broadcast_to(np.radians(ELEVATIONS_DEG[laser]), a.shape)
    return np.stack([np.cos(w) * np.sin(a), np.cos(w) * np.cos(a), np.sin(w)], axis=-1)


def scan_vlp16(scene: Scene, t0: float, t1: float, pose_fn: Callable[[np.ndarray], np.ndarray],
               seed: int = 0, cfg: Vlp16Config | None = None) -> Vlp16Scan:
    """Simulate VLP-16 packets over controller time [t0, t1); `pose_fn(t)` → world-from-sensor."""
    cfg = cfg or Vlp16Config()
    rng = np.random.default_rng(seed + 1606)
    # the device clock (UTC) counts whole µs; keep the large UTC offset out of the float maths
    off_int = float(np.floor(cfg.utc_offset_s))
    off_frac = cfg.utc_offset_s - off_int
    # packets on one global grid (every 1327.104 µs), those starting in [t0, t1): consecutive
    # windows partition the stream
    k0 = int(np.ceil(round((off_frac + t0) * 1e6 / PACKET_US, 6)))
    k1 = int(np.ceil(round((off_frac + t1) * 1e6 / PACKET_US, 6)))
    pk_us = np.arange(k0, k1) * PACKET_US  # µs after UTC second `off_int`
    blk = np.arange(12)
    ch = np.arange(32)
    offs = blk[:, None] * BLOCK_US + (ch[None, :] // 16) * SEQUENCE_US + (ch[None, :] % 16) * LASER_US
    t = (pk_us[:, None, None] + offs[None]) * 1e-6 - off_frac
    rate = 360.0 * cfg.rpm / 60.0
    az_fire = (cfg.azimuth0_deg + rate * t) % 360.0
    az_block = az_fire[:, :, 0]
    d = firing_directions(az_fire, ch % 16)
    flat_t = t.reshape(-1)
    dl = d.reshape(-1, 3)
    ol = np.zeros_like(dl)  # beam origins: each laser sits slightly above or below the centre
    ol[:, 2] = np.broadcast_to(VERTICAL_OFFSET_MM[ch % 16] * 1e-3, t.shape).reshape(-1)
    T = np.asarray(pose_fn(flat_t), dtype=np.float64)
    if T.shape == (4, 4):
        o = ol @ T[:3, :3].T + T[:3, 3]
        dw = dl @ T[:3, :3].T
    else:
        o = np.einsum("nij,nj->ni", T[:, :3, :3], ol) + T[:, :3, 3]
        dw = np.einsum("nij,nj->ni", T[:, :3, :3], dl)
    dist, refl, normal, _ = scene.cast(np.ascontiguousarray(o), np.ascontiguousarray(dw))
    cos_inc = np.abs((normal * dw).sum(axis=1))
    apparent = refl * cos_inc
    max_r = cfg.max_range_m * np.sqrt(np.clip(apparent / 0.3, 0.0, 1.0))
    hit = np.isfinite(dist) & (dist >= cfg.min_range_m) & (dist <= max_r)
    meas = np.where(hit, dist + rng.normal(0.0, cfg.range_sigma_m, dist.size), 0.0)
    world = np.where(hit[:, None], o + dw * dist[:, None], np.nan)
    sensor = np.where(hit[:, None], ol + dl * dist[:, None], np.nan)
    shape = t.shape
    return Vlp16Scan(t=t, azimuth_deg=az_block, distance=np.maximum(meas, 0.0).reshape(shape),
                     reflectivity=np.where(hit, np.clip(np.rint(apparent * 100.0), 1, 100), 0).astype(np.uint8).reshape(shape),
                     world=world.reshape(shape + (3,)), sensor=sensor.reshape(shape + (3,)),
                     timestamp_us=((int(off_int) % 3600) * 1_000_000 + np.floor(pk_us).astype(np.int64)) % 3_600_000_000,
                     cfg=cfg)


def vlp16_packets(scan: Vlp16Scan) -> np.ndarray:
    """(P, 1206) uint8 VLP-16 data packets (product 0x22, strongest return)."""
    from toolkit.io.velodyne import encode_vlp16_packets

    return encode_vlp16_packets(scan.azimuth_deg, scan.distance, scan.reflectivity, scan.timestamp_us,
                                return_mode=0x37, product=0x22)


def write_vlp16_pcap(path: str | os.PathLike, scan: Vlp16Scan, seed: int = 0) -> int:
    """Write the scan's packets (UDP 2368 → 2368) with host arrival times (UTC host clock)."""
    from toolkit.io.pcap import write_pcap_arrays

    rng = np.random.default_rng(seed + 2368)
    packets = vlp16_packets(scan)
    send = scan.cfg.utc_offset_s + (scan.t[:, -1, -1] + 20e-6)
    host = send + scan.cfg.latency_s + rng.exponential(scan.cfg.jitter_s, len(send))
    return write_pcap_arrays(path, host, DATA_PORT, DATA_PORT, packets, sort=True)
